"""The viser server: the rig's scene, the sliders, the chin handle, the timeline and "set key".

:class:`JawViewer` owns one ``viser.ViserServer``. Every browser connected to
it sees the same pose (:class:`usdjaw.view.state.JawState`); :attr:`JawViewer.state`
is what the server computed last, which tests read back in the same process.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from usdjaw.errors import InputError
from usdjaw.view.camera import SCENE_PER_MM, side_view
from usdjaw.view.compare import TraditionalRig
from usdjaw.view.keys import KeyWriter
from usdjaw.view.scene import RigScene, blue_to_red
from usdjaw.view.state import JawState, PoseState, pose_quaternion
from usdjaw.view.takes import Take, vertex_errors

__all__ = ["JawViewer", "check_port"]

_SKULL_COLOR = (225, 220, 205)
_MANDIBLE_COLOR = (240, 200, 150)
_CURVE_COLOR = (60, 110, 255)
_CENTER_COLOR = (30, 200, 80)
_PROJECTED_COLOR = (230, 40, 40)
_COMPARE_COLOR = (70, 120, 255)
#: Length of the chin handle's arrows: 20 mm, about the envelope's depth, so they reach past it.
HANDLE_MM = 20.0
#: Largest error of the heat map's colour bar, mm: errors at or beyond it are red.
HEAT_TOP_MM = 0.5


def check_port(host: str, port: int) -> None:
    """Refuse a port that another process listens on (viser would silently take the next one).

    Raises
    ------
    InputError
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise InputError(
                f"port {port} on {host} is in use ({exc.strerror}); pick a free one with --port, or --port 0 for any"
            ) from None


def _free_port(host: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((host, 0))
        return probe.getsockname()[1]


def _mm(points) -> np.ndarray:
    return np.asarray(points, dtype=np.float64) * SCENE_PER_MM


class JawViewer:
    """A running viewer of one rig.

    Parameters
    ----------
    scene : RigScene
    take : Take, optional
        Frames for the timeline.
    keys : KeyWriter, optional
        Where "set key" writes; without it the button is disabled.
    host : str
    port : int
        0 picks a free port.
    compare : TraditionalRig, optional
        A traditional rig drawn as a second (blue, translucent) mandible, driven by the same chin point.
    prepare : bool
        Build the envelope's inside/outside grid on a background thread (18 s on a loaded 2-core
        machine), so that chin queries get faster once it is there. The poses are the same without it.
    """

    def __init__(self, scene: RigScene, take: Take | None = None, keys: KeyWriter | None = None,
                 host: str = "127.0.0.1", port: int = 8080, compare: TraditionalRig | None = None,
                 prepare: bool = True) -> None:
        import viser

        if port == 0:
            port = _free_port(host)
        check_port(host, port)
        self.scene = scene
        self.take = take
        self.keys = keys
        self.compare = compare
        self.compare_pose: np.ndarray | None = None
        self.jaw = JawState(scene.rig)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        if self.server.get_port() != port:  # another process took the port between the check and the bind
            self.server.stop()
            raise InputError(f"port {port} on {host} is in use; pick a free one with --port")
        self.host, self.port = host, port
        self.last_key_error: str | None = None
        self._playing = threading.Event()
        self._closed = threading.Event()
        self._pending: tuple[str, bool] | None = None
        self._wake = threading.Condition()
        self._build_scene()
        self._build_gui()
        self._show(self.jaw.current, move_handle=True, sync_sliders=True)
        self._player = threading.Thread(target=self._play_loop, name="usdjaw-view-play", daemon=True)
        self._player.start()
        self._worker = threading.Thread(target=self._work_loop, name="usdjaw-view-pose", daemon=True)
        self._worker.start()
        if prepare:
            threading.Thread(target=scene.rig.prepare_direct_manipulation, name="usdjaw-view-grid", daemon=True).start()

    # -- state ---------------------------------------------------------------------------------

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def state(self) -> PoseState:
        """The pose the server computed last."""
        return self.jaw.current

    def close(self) -> None:
        """Stop playing and computing, then the server (so nothing is sent to a stopped server)."""
        self._closed.set()
        self._playing.clear()
        with self._wake:
            self._wake.notify()
        for thread in (self._worker, self._player):
            thread.join(timeout=5.0)
        self.server.stop()

    # -- scene ---------------------------------------------------------------------------------

    def _build_scene(self) -> None:
        s, api = self.scene, self.server.scene
        api.set_up_direction("+y")
        self.camera = side_view(s.mandible.vertices if s.mandible is not None else s.surface.vertices)
        if s.skull is not None:
            api.add_mesh_simple("/skull", _mm(s.skull.vertices), s.skull.faces, color=_SKULL_COLOR, opacity=0.35)
        self.jaw_node = api.add_frame("/jaw", show_axes=False)
        if s.mandible is not None:
            self.mandible_node = api.add_mesh_simple("/jaw/mandible", _mm(s.mandible.vertices), s.mandible.faces,
                                                     color=_MANDIBLE_COLOR)
        self.heat_node = None
        self.compare_node = None
        if self.compare is not None and s.mandible is not None:
            self.compare_node = api.add_frame("/compare", show_axes=False)
            api.add_mesh_simple("/compare/mandible", _mm(s.mandible.vertices), s.mandible.faces, color=_COMPARE_COLOR,
                                opacity=0.5)
        colors = blue_to_red(s.surface_measure) if s.surface_measure is not None else None
        self.surface_node = self._colored_mesh("/envelope/surface", s.surface.vertices, s.surface.faces, colors,
                                               (120, 150, 255), opacity=0.45)
        segments = [np.stack([c[:-1], c[1:]], axis=1) for c in s.curves if len(c) > 1]
        self.curves_node = None
        if segments:
            self.curves_node = api.add_line_segments("/envelope/curves", _mm(np.concatenate(segments)),
                                                     colors=_CURVE_COLOR, thickness=2.0, thickness_units="screen",
                                                     visible=False)
        self.centers_node = api.add_point_cloud("/centers", _mm(s.centers), colors=_CENTER_COLOR, point_size=0.012,
                                                point_shape="circle")
        self.handle = api.add_transform_controls("/chin", scale=HANDLE_MM * SCENE_PER_MM, disable_rotations=True,
                                                 depth_test=False, line_width=4.0)
        self.handle.on_update(self._on_handle)
        self.projected_node = api.add_icosphere("/projected", radius=1.2 * SCENE_PER_MM, color=_PROJECTED_COLOR,
                                                visible=False)
        self.server.on_client_connect(self._on_connect)

    def _colored_mesh(self, name, vertices, faces, colors, color, opacity=None, parent_visible=True):
        api = self.server.scene
        if colors is None:
            return api.add_mesh_simple(name, _mm(vertices), faces, color=color, opacity=opacity, side="double")
        import trimesh

        mesh = trimesh.Trimesh(_mm(vertices), faces, process=False)
        mesh.visual.vertex_colors = np.column_stack([colors, np.full(len(colors), 255, np.uint8)])
        return api.add_mesh_trimesh(name, mesh)

    def _on_connect(self, client) -> None:
        cam = self.camera
        client.camera.up_direction = tuple(cam.up)
        client.camera.position = tuple(_mm(cam.position))
        client.camera.look_at = tuple(_mm(cam.look_at))

    # -- gui -----------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.server.gui
        self.sliders = [gui.add_slider(name, min=0.0, max=1.0, step=0.001, initial_value=0.0)
                        for name in ("sx", "sy", "sz")]
        for slider in self.sliders:
            slider.on_update(self._on_slider)
        self.status = gui.add_markdown("")
        self.compare_status = gui.add_markdown("")
        if self.compare_node is not None:
            self.show_compare = gui.add_checkbox(f"{self.compare.rig} rig (blue)", initial_value=True)
            self.show_compare.on_update(lambda _: setattr(self.compare_node, "visible", self.show_compare.value))
        self.envelope_mode = gui.add_dropdown("envelope", ("surface", "curves", "off"), initial_value="surface")
        self.envelope_mode.on_update(lambda _: self._show_envelope())
        self.show_centers = gui.add_checkbox("RBF centres", initial_value=True)
        self.show_centers.on_update(lambda _: setattr(self.centers_node, "visible", self.show_centers.value))
        self.legend = gui.add_markdown(self._legend())
        if self.take is not None and self.take.truth is not None:
            # The heat map's colour bar: the ramp of scene.blue_to_red, 0 to HEAT_TOP_MM.
            gui.add_html(
                '<div style="padding:0 0.75em"><div style="height:0.6em;background:linear-gradient(to right,'
                'rgb(0,51,255),rgb(255,51,0))"></div><div style="display:flex;justify-content:space-between;'
                f'font-size:0.8em"><span>0 mm</span><span>{HEAT_TOP_MM / 2:g}</span><span>{HEAT_TOP_MM:g} mm'
                '</span></div></div>')
        times = self.take.times if self.take is not None else np.array([0.0, 100.0])
        self.timeline = gui.add_slider("frame", min=float(times[0]), max=float(times[-1]), step=1.0,
                                       initial_value=float(times[0]))
        self.timeline.on_update(self._on_timeline)
        self.play = gui.add_checkbox("play", initial_value=False, disabled=self.take is None)
        self.play.on_update(lambda _: self._playing.set() if self.play.value else self._playing.clear())
        self.heat = gui.add_checkbox("error heat map", initial_value=False,
                                     disabled=self.take is None or self.take.truth is None or self.scene.mandible is None)
        self.heat.on_update(lambda _: self._show(self.state))
        self.key_button = gui.add_button("set key", disabled=self.keys is None)
        self.key_button.on_click(self._on_key)
        self.overwrite = gui.add_checkbox("overwrite keys file", initial_value=False, disabled=self.keys is None)
        self.key_status = gui.add_markdown(f"keys: {self.keys.path}" if self.keys is not None else "keys: none (--keys)")

    def _legend(self) -> str:
        lines = []
        if self.scene.surface_measure is not None:
            top = float(self.scene.surface_measure.max())
            lines.append(f"envelope colour: Eq. 15 measure, blue 0 to red {top:.3g}")
        if self.take is not None and self.take.truth is not None:
            lines.append(f"heat map: vertex error, blue 0 mm to red {HEAT_TOP_MM:g} mm")
        return "  \n".join(lines)

    def _show_envelope(self) -> None:
        mode = self.envelope_mode.value
        self.surface_node.visible = mode == "surface"
        if self.curves_node is not None:
            self.curves_node.visible = mode == "curves"

    # -- events --------------------------------------------------------------------------------

    def _on_slider(self, event) -> None:
        if event.client is None:  # set by the server to follow a drag or a take
            return
        self._request("sliders")

    def _on_handle(self, event) -> None:
        self._request("chin", end=event.phase == "end")

    def _request(self, kind: str, end: bool = False) -> None:
        """Queue a recomputation from the current controls; the newest input wins.

        viser runs sync callbacks on a thread pool, possibly out of order, but
        it updates the handle's and the sliders' values in message order before
        calling them. One worker reading those values when it computes
        therefore always ends on the last input, and drops the intermediate
        ones it could not keep up with instead of falling behind.
        """
        with self._wake:
            self._pending = (kind, end or (self._pending is not None and self._pending[1]))
            self._wake.notify()

    def _work_loop(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._closed.is_set():
                    self._wake.wait(0.5)
                if self._closed.is_set():
                    return
                kind, end = self._pending
                self._pending = None
            try:
                self.apply(kind, end)
            except Exception as exc:  # noqa: BLE001 -- shown in the browser; the server goes on
                self.status.content = f"**error**: {exc}"

    def apply(self, kind: str, end: bool = False) -> PoseState:
        """Compute and show the pose for the current sliders (``"sliders"``) or handle (``"chin"``).

        ``end``: the drag was released, so the handle is snapped onto the envelope
        in the dragging browser too (viser does not echo it during a drag).
        """
        if kind == "sliders":
            state = self.jaw.set_sliders([s.value for s in self.sliders])
            self._show(state, move_handle=True)
        else:
            state = self.jaw.set_chin(np.asarray(self.handle.position, dtype=np.float64) / SCENE_PER_MM)
            self._show(state, move_handle=end, sync_sliders=True)
        return state

    def _on_timeline(self, event) -> None:
        if event.client is None or self.take is None:
            return
        self.show_frame(self.timeline.value)

    def _on_key(self, event) -> None:
        if self.keys is None:
            return
        if self.overwrite.value:
            self.keys.confirmed = True
        try:
            path = self.keys.set_key(self.timeline.value, self.state.sliders)
        except Exception as exc:  # shown in the browser; the session goes on
            self.last_key_error = str(exc)
            self.key_status.content = f"keys: **not written**: {exc}"
            return
        self.last_key_error = None
        self.key_status.content = f"keys: {len(self.keys.keys)} written to {path}"

    def set_sliders(self, sliders) -> PoseState:
        """Pose the rig from slider values (3,) as if the browser had moved them (``--sliders``)."""
        state = self.jaw.set_sliders(np.clip(np.asarray(sliders, dtype=np.float64).reshape(3), 0.0, 1.0))
        self._show(state, move_handle=True, sync_sliders=True)
        return state

    def show_frame(self, frame: float) -> PoseState:
        """Show the take's frame nearest ``frame``."""
        i = int(np.clip(np.searchsorted(self.take.times, frame), 0, len(self.take.times) - 1))
        self.timeline.value = float(self.take.times[i])
        state = self.jaw.set_take_frame(self.take.times[i], self.take.poses[i])
        self._show(state, move_handle=True, sync_sliders=True)
        return state

    def _play_loop(self) -> None:
        i = 0
        while not self._closed.is_set():
            if not self._playing.wait(0.1) or self.take is None:
                continue
            start = time.perf_counter()
            i = (int(np.searchsorted(self.take.times, self.timeline.value)) + 1) % len(self.take.times)
            self.show_frame(self.take.times[i])
            time.sleep(max(0.0, 1.0 / self.take.fps - (time.perf_counter() - start)))

    # -- drawing -------------------------------------------------------------------------------

    def _show(self, state: PoseState, move_handle: bool = False, sync_sliders: bool = False) -> None:
        wxyz, t = pose_quaternion(state.pose)
        with self.server.atomic():
            self.jaw_node.wxyz, self.jaw_node.position = wxyz, _mm(t)
            if move_handle:
                self.handle.position = _mm(state.chin)
            if sync_sliders:
                for slider, value in zip(self.sliders, state.sliders.tolist()):
                    slider.value = round(value, 3)
            projected = state.requested_chin is not None and not state.inside
            self.projected_node.visible = projected
            if projected:
                self.projected_node.position = _mm(state.chin)
            self._show_heat(state)
        self._show_compare(state)
        where = "projected onto the envelope" if projected else "inside the envelope"
        frame = "" if state.frame is None else f"  \nframe {state.frame:g} (time code {state.frame:g}, " \
            f"{state.frame / self.take.fps:.2f} s)"
        self.status.content = (f"chin ({state.chin[0]:.2f}, {state.chin[1]:.2f}, {state.chin[2]:.2f}) mm, {where}  \n"
                               f"sliders {state.sliders[0]:.3f}, {state.sliders[1]:.3f}, {state.sliders[2]:.3f}{frame}")

    def _show_compare(self, state: PoseState) -> None:
        if self.compare is None:
            return
        pose, miss = self.compare.pose_for_chin(state.chin)
        self.compare_pose = pose
        text = f"{self.compare.rig} rig: chin missed by {miss:.3f} mm"
        if self.compare_node is not None:
            wxyz, t = pose_quaternion(pose)
            self.compare_node.wxyz, self.compare_node.position = wxyz, _mm(t)
            gap = self.compare.difference_mm(pose, state.pose, self.scene.mandible.vertices)
            text += f"; mandibles up to {gap:.2f} mm apart"
        self.compare_status.content = text

    def _show_heat(self, state: PoseState) -> None:
        take, mandible = self.take, self.scene.mandible
        on = self.heat.value and take is not None and take.truth is not None and mandible is not None
        if not on:
            if self.heat_node is not None:
                self.heat_node.remove()
                self.heat_node = None
                self.mandible_node.visible = True
            return
        i = int(np.clip(np.searchsorted(take.times, self.timeline.value), 0, len(take.times) - 1))
        errors = vertex_errors(state.pose, take.truth[i], mandible.vertices)
        if self.heat_node is not None:
            self.heat_node.remove()
        self.heat_node = self._colored_mesh("/jaw/heat", mandible.vertices, mandible.faces,
                                            blue_to_red(errors, HEAT_TOP_MM), None)
        self.mandible_node.visible = False
