"""Property tests (hypothesis) of every reader: valid data or a UsdjawError naming the file.

Readers fuzzed: landmarks JSON, slider/chin curves CSV, corpus npz, OBJ/PLY
meshes, target poses JSON and JawRig prims in USD layers (through pxr edits
and text edits of the .usda). For the rig, ``usdjaw validate`` must report
errors exactly when ``load_rig`` refuses, and a rig that loads poses finitely
and rigidly. Examples are derandomised (the same every run); the counts keep
the file under a minute on one core.
"""

from __future__ import annotations

import copy
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import usd_fixtures as fx
from fuzz_strategies import fresh, holds_contract, json_values, nasty_numbers, read_or_refuse, replacement_values
from usdjaw.errors import UsdjawError
from usdjaw.io.corpus import load_corpus
from usdjaw.io.curves import MAX_CHIN_MM, read_curves
from usdjaw.io.landmarks import LANDMARK_KEYS, MAX_COORDINATE_MM, load_landmarks
from usdjaw.io.mesh import MAX_COORDINATE_MM as MESH_MAX_MM
from usdjaw.io.mesh import load_mesh
from usdjaw.io.target_poses import load_target_poses
from usdjaw.solve.transforms import RIGID_TOLERANCE, rigidity_error
from usdjaw.solve.landmarks import Landmarks


def fuzz(examples: int):
    return settings(max_examples=examples, derandomize=True, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


#: Byte strings no reader should choke on.
SPECIAL_BYTES = [
    b"", b"\x00", b"\xff\xfe\x00\x00", b"\xef\xbb\xbf", b"\xef\xbb\xbf{}", b"\x80abc", b"PK\x03\x04",
    b"[" * 100_000, b"{\"a\":" * 50_000, b"1" * 5000, b"-" + b"9" * 4400, b"NaN", b"Infinity",
    "é".encode("latin-1"), "{}".encode("utf-16"), b"\r\n\r\n", b"\x1a",
]
raw_bytes = st.one_of(st.binary(max_size=300), st.sampled_from(SPECIAL_BYTES))


# ============================================================================= landmarks JSON
VALID_LANDMARKS = {"units": "mm", "condyle_left": [49.2, -7.5, -14.6], "condyle_right": [-48.8, -8.1, -15.0],
                   "chin": [0.3, -41.5, 80.0]}
UNIT_VARIANTS = ["mm", "cm", "m", "MM", "Mm", " mm", "millimetres", "in", "", None, 1, 0.001, ["mm"], {"mm": 1},
                 True]


def check_landmarks_result(out) -> None:
    assert isinstance(out, Landmarks) and set(out) == set(LANDMARK_KEYS)
    for value in out.values():
        assert isinstance(value, np.ndarray) and value.shape == (3,) and value.dtype == np.float64
        assert np.isfinite(value).all() and np.abs(value).max() <= MAX_COORDINATE_MM


@st.composite
def mutated_landmarks(draw):
    data = copy.deepcopy(VALID_LANDMARKS)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["drop", "rename", "replace", "coordinate", "units", "scale", "extra"]))
        key = draw(st.sampled_from(sorted(data))) if data else None
        if op == "drop" and key:
            del data[key]
        elif op == "rename" and key:
            data[draw(st.sampled_from(["Chin", "chin ", "condyleLeft", "", "units", "condyle_right"]) | st.text(max_size=6))] = data.pop(key)
        elif op == "replace" and key:
            data[key] = draw(replacement_values)
        elif op == "coordinate" and key and isinstance(data[key], list) and data[key]:
            data[key][draw(st.integers(0, len(data[key]) - 1))] = draw(nasty_numbers | replacement_values)
        elif op == "units":
            data["units"] = draw(st.sampled_from(UNIT_VARIANTS))
        elif op == "scale":
            factor = draw(st.sampled_from([0.0, 1e-3, 0.1, 10.0, 1000.0, -1.0, 1e6]))
            for k in LANDMARK_KEYS:
                if isinstance(data.get(k), list) and all(isinstance(v, float) or type(v) is int and abs(v) < 1e300
                                                         for v in data[k]):
                    data[k] = [v * factor for v in data[k]]
        elif op == "extra":
            data[draw(st.text(max_size=8))] = draw(json_values)
    return data


@fuzz(300)
@given(value=json_values)
def test_landmarks_any_json_value(folder, value):
    holds_contract(folder, ".json", json.dumps(value), load_landmarks, check_landmarks_result)


@fuzz(400)
@given(data=mutated_landmarks())
@example(data={**VALID_LANDMARKS, "chin": [10**400, 0, 0]})
@example(data={**VALID_LANDMARKS, "units": ["mm"]})
@example(data={**VALID_LANDMARKS, "units": "m", "chin": [0.3, -41.5, 9000.0]})
def test_landmarks_mutations(folder, data):
    holds_contract(folder, ".json", json.dumps(data), load_landmarks, check_landmarks_result)


@fuzz(200)
@given(raw=raw_bytes)
def test_landmarks_raw_bytes(folder, raw):
    holds_contract(folder, ".json", raw, load_landmarks, check_landmarks_result)


def test_valid_landmarks_still_load(folder):
    path = fresh(folder, ".json")
    path.write_text(json.dumps(VALID_LANDMARKS))
    check_landmarks_result(load_landmarks(path))
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps(VALID_LANDMARKS).encode())  # a BOM (Windows editors)
    check_landmarks_result(load_landmarks(path))


# ============================================================================= curves CSV
def valid_curves(kind: str, rows: int = 5) -> list[list[str]]:
    header = ["frame", "sx", "sy", "sz"] if kind == "sliders" else ["frame", "x", "y", "z"]
    base = [0.1, 0.5, 0.25] if kind == "sliders" else [0.3, -41.5, 80.0]
    return [header] + [[str(i)] + [repr(v + 0.01 * i) for v in base] for i in range(rows)]


SPECIAL_CELLS = ["1_0", "0x10", "nan", "NaN", "-nan", "1e999", "-1e999", "inf", "Infinity", " 1", "1 ", "", "1,5",
                 "\u0661", "\uff11", "\u00bd", "1e308", "-0", "+.5", "5.", ".", "e5", "1e-400", "0b1", "True",
                 "1e4000", "9" * 400, "1.5.2", "--1", "1e", "\t2", "2\u00a0", "1e5", "-2e4", "3.0e+00"]


@st.composite
def mutated_curves(draw):
    kind = draw(st.sampled_from(["sliders", "chin"]))
    rows = valid_curves(kind, draw(st.integers(1, 6)))
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["cell", "shuffle", "duplicate", "header", "drop", "widen", "frame"]))
        if op == "cell":
            r = draw(st.integers(0, len(rows) - 1))
            if rows[r]:
                c = draw(st.integers(0, len(rows[r]) - 1))
                rows[r][c] = draw(st.sampled_from(SPECIAL_CELLS) | st.text(max_size=5))
        elif op == "shuffle" and len(rows) > 2:
            body = rows[1:]
            rows = rows[:1] + draw(st.permutations(body))
        elif op == "duplicate":
            r = draw(st.integers(0, len(rows) - 1))
            rows.insert(r, list(rows[r]))
        elif op == "header":
            rows[0] = draw(st.sampled_from([
                ["Frame", *rows[0][1:]], ["frame", *rows[0][1:3]], [*rows[0], "w"], [" frame ", *rows[0][1:]],
                list(reversed(rows[0])), ["frame", "sx", "sy", "sz"], ["frame", "x", "y", "z"], [],
            ]))
        elif op == "drop" and len(rows) > 1:
            del rows[draw(st.integers(0, len(rows) - 1))]
        elif op == "widen":
            r = draw(st.integers(0, len(rows) - 1))
            rows[r] = rows[r] + [draw(st.sampled_from(["", "0", "x"]))]
        elif op == "frame":
            r = draw(st.integers(1, len(rows) - 1)) if len(rows) > 1 else 0
            if rows[r]:
                rows[r][0] = draw(st.sampled_from(["0.5", "-1", "1e300", "1e308", "100000000000000000000", "2.0"]))
    newline = draw(st.sampled_from(["\n", "\r\n", "\r", "\n\n", " \n"]))
    text = newline.join(",".join(row) for row in rows) + draw(st.sampled_from(["", newline, "\n\n  \n"]))
    prefix = draw(st.sampled_from(["", "\ufeff", " ", "\n"]))
    return kind, prefix + text, draw(st.booleans())


def check_curves_result(out, kind: str, contiguous: bool) -> None:
    frames, values = out
    assert frames.ndim == 1 and len(frames) > 0 and values.shape == (len(frames), 3)
    assert np.isfinite(frames).all() and np.isfinite(values).all()
    assert np.all(np.diff(frames) > 0)
    if kind == "chin":
        assert np.abs(values).max() <= MAX_CHIN_MM
    if contiguous:
        assert np.all(np.diff(frames) == 1) and np.all(frames == np.round(frames))


@fuzz(400)
@given(case=mutated_curves())
def test_curves_mutations(folder, case):
    kind, text, contiguous = case
    holds_contract(folder, ".csv", text.encode("utf-8"), read_curves, lambda out: check_curves_result(out, kind, contiguous), kind, contiguous=contiguous)


@fuzz(200)
@given(kind=st.sampled_from(["sliders", "chin"]), text=st.text(max_size=200), header=st.booleans())
def test_curves_any_text(folder, kind, text, header):
    path = fresh(folder, ".csv")
    if header:
        text = ",".join(valid_curves(kind)[0]) + "\n" + text
    path.write_bytes(text.encode("utf-8", "surrogatepass"))
    out = read_or_refuse(read_curves, path, kind)
    if out is not None:
        check_curves_result(out, kind, False)


@fuzz(150)
@given(kind=st.sampled_from(["sliders", "chin"]), raw=raw_bytes)
@example(kind="sliders", raw=b"frame,sx,sy,sz\n0," + b"1" * 200_000 + b",0,0\n")  # beyond csv's field limit
@example(kind="sliders", raw=b"frame,sx,sy,sz\n0,\"0.5,0,0\n")
def test_curves_raw_bytes(folder, kind, raw):
    holds_contract(folder, ".csv", raw, read_curves, lambda out: check_curves_result(out, kind, False), kind)


def test_valid_curves_variants_still_load(folder):
    for kind in ("sliders", "chin"):
        text = "\n".join(",".join(r) for r in valid_curves(kind)) + "\n"
        for variant in (text, text.replace("\n", "\r\n"), "\ufeff" + text):
            path = fresh(folder, ".csv")
            path.write_bytes(variant.encode("utf-8"))
            frames, values = read_curves(path, kind, contiguous=True)
            assert frames.tolist() == [0, 1, 2, 3, 4] and values.shape == (5, 3)


# ============================================================================= corpus npz
def _savez(path: Path, arrays: dict, compressed: bool = False) -> None:
    buffer = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buffer, **arrays)
    path.write_bytes(buffer.getvalue())


HUGE = [1e300, 1e308, -1e308, 1e200, 1e16, np.finfo(np.float64).max]


@st.composite
def corpus_arrays(draw):
    frames = draw(st.integers(0, 5))
    poses = fx.random_poses(frames, seed=draw(st.integers(0, 3))) if frames else np.zeros((0, 4, 4))
    arrays: dict = {"poses": poses}
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["dtype", "shape", "entry", "translation", "scale", "mirror", "extra", "times",
                                   "skull", "object", "drop", "random"]))
        p = arrays.get("poses")
        if op == "dtype" and isinstance(p, np.ndarray) and p.dtype.kind == "f":
            arrays["poses"] = p.astype(draw(st.sampled_from(
                [np.float32, np.float16, np.int64, np.uint8, np.bool_, np.complex128, "U8", "S4", np.longdouble])))
        elif op == "shape" and isinstance(p, np.ndarray):
            shape = draw(st.sampled_from([(4, 4), (len(p), 16), (len(p), 3, 4), (len(p), 4, 4, 1), (), (0,)]))
            arrays["poses"] = np.resize(p, shape) if p.size else np.zeros(shape)
        elif op == "entry" and isinstance(p, np.ndarray) and p.size and p.dtype.kind == "f":
            p = p.copy()
            p.reshape(-1)[draw(st.integers(0, p.size - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf, *HUGE, 0.0]))
            arrays["poses"] = p
        elif op == "translation" and isinstance(p, np.ndarray) and p.ndim == 3 and p.shape[1:] == (4, 4) and len(p):
            p = np.array(p, dtype=np.float64)
            p[:, :3, 3] = draw(st.sampled_from(HUGE))
            arrays["poses"] = p
        elif op == "scale" and isinstance(p, np.ndarray) and p.ndim == 3 and p.shape[1:] == (4, 4) and len(p):
            p = np.array(p, dtype=np.float64)
            p[:, :3, :3] *= draw(st.sampled_from([0.0, 1.0 + 1e-3, 2.0, 1.0 + 1e-7]))
            arrays["poses"] = p
        elif op == "mirror" and isinstance(p, np.ndarray) and p.ndim == 3 and p.shape[1:] == (4, 4) and len(p):
            p = np.array(p, dtype=np.float64)
            p[:, 0, :3] *= -1
            arrays["poses"] = p
        elif op == "extra":
            arrays[draw(st.sampled_from(["extra", "meta", "Poses", "frames"]))] = np.arange(3)
        elif op == "times":
            n = len(p) if isinstance(p, np.ndarray) and p.ndim else 0
            arrays["times"] = draw(st.sampled_from([
                np.arange(n, dtype=np.float64), np.arange(n + 1, dtype=np.float64), np.full(n, np.nan),
                np.arange(n).astype("U3"), np.arange(n).reshape(-1, 1), np.float64(3.0), np.full(n, 1e308),
                np.arange(n, dtype=np.int8), np.arange(n)[::-1].astype(np.float64), np.full(n, np.inf),
                np.array([True] * n), np.arange(n, dtype=np.complex64),
            ]))
        elif op == "skull":
            n = len(p) if isinstance(p, np.ndarray) and p.ndim else 0
            skull = fx.random_poses(n, seed=7) if n else np.zeros((0, 4, 4))
            kind = draw(st.sampled_from(["rigid", "huge", "nan", "short", "scaled", "flat"]))
            if kind == "huge" and n:
                skull[:, :3, 3] = draw(st.sampled_from(HUGE))
            elif kind == "nan" and n:
                skull[0, 1, 1] = np.nan
            elif kind == "short":
                skull = skull[1:]
            elif kind == "scaled" and n:
                skull[:, :3, :3] *= 1.5
            elif kind == "flat":
                skull = skull.reshape(n, 16)
            arrays["skull"] = skull
        elif op == "object":
            key = draw(st.sampled_from(["poses", "times", "skull", "other"]))
            arrays[key] = np.array([{"a": 1}, None], dtype=object)
        elif op == "drop" and "poses" in arrays:
            del arrays["poses"]
        elif op == "random":
            arrays["poses"] = np.asarray(draw(st.lists(nasty_numbers.filter(lambda v: abs(v) < 1e308 if isinstance(v, int) else True).map(float), min_size=16, max_size=16))).reshape(1, 4, 4)
    return arrays, draw(st.booleans())


def check_corpus_result(corpus) -> None:
    poses, times = corpus.poses, corpus.times
    assert poses.dtype == np.float64 and poses.ndim == 3 and poses.shape[1:] == (4, 4) and len(poses) > 0
    assert np.isfinite(poses).all() and np.max(rigidity_error(poses)) <= RIGID_TOLERANCE
    assert times.shape == (len(poses),) and np.isfinite(times).all() and times.dtype == np.float64
    assert len(corpus.sha256) == 64


@fuzz(300)
@given(case=corpus_arrays())
def test_corpus_arrays(folder, case):
    arrays, compressed = case
    path = fresh(folder, ".npz")
    _savez(path, arrays, compressed)
    out = read_or_refuse(load_corpus, path)
    if out is not None:
        check_corpus_result(out)


def _valid_corpus_bytes(compressed: bool) -> bytes:
    buffer = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buffer, poses=fx.random_poses(40, seed=1), times=np.arange(40.0))
    return buffer.getvalue()


VALID_NPZ = {False: _valid_corpus_bytes(False), True: _valid_corpus_bytes(True)}


@fuzz(300)
@given(compressed=st.booleans(), cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 7)), max_size=4),
       truncate=st.booleans())
def test_corpus_damaged_zip(folder, compressed, cut, flips, truncate):
    raw = bytearray(VALID_NPZ[compressed])
    for where, bit in flips:
        raw[min(int(where * len(raw)), len(raw) - 1)] ^= 1 << bit
    if truncate:
        raw = raw[: int(cut * len(raw))]
    holds_contract(folder, ".npz", bytes(raw), load_corpus, check_corpus_result)


@fuzz(100)
@given(raw=raw_bytes)
def test_corpus_raw_bytes(folder, raw):
    holds_contract(folder, ".npz", raw, load_corpus, check_corpus_result)


@pytest.mark.parametrize("header", [b"{'descr': '<f8', 'fortran_order': False, 'shape': (10000000000000, 4, 4), }",
                                    b"{'descr': '<f8', 'fortran_order': False, 'shape': (-1, 4, 4), }",
                                    b"{'descr': 'O', 'fortran_order': False, 'shape': (1,), }",
                                    b"{'descr': '<f8', 'fortran_order': False, 'shape': (1, 4, 4), 'x': __import__('os'), }",
                                    b"garbage"])
def test_corpus_forged_npy_header(folder, header):
    """A hand-made .npy inside the zip: absurd shapes, pickles, code in the header."""
    header = header.ljust(118) + b"\n"
    npy = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + b"\x00" * 128
    path = fresh(folder, ".npz")
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("poses.npy", npy)
    assert read_or_refuse(load_corpus, path) is None


# ============================================================================= meshes
VALID_OBJ = ["v 0 0 0", "v 10 0 0", "v 0 10 0", "v 0 0 10", "f 1 2 3", "f 1 2 4", "f 1 3 4", "f 2 3 4"]
VALID_PLY_HEADER = ["ply", "format ascii 1.0", "element vertex 4", "property float x", "property float y",
                    "property float z", "element face 4", "property list uchar int vertex_indices", "end_header"]
VALID_PLY_BODY = ["0 0 0", "10 0 0", "0 10 0", "0 0 10", "3 0 1 2", "3 0 1 3", "3 0 2 3", "3 1 2 3"]
OBJ_LINES = ["v nan 0 0", "v 1e200 0 0", "v 1e999 0 0", "v inf inf inf", "v 1 2", "v a b c", "f 1 2 99", "f 0 1 2",
             "f -1 -2 -3", "f -99 1 2", "f 1 2", "f 1/1 2/2 3/3", "f 1 2 3 4 5", "f 1.5 2 3", "vt 0 0", "vn 0 0 1",
             "o x", "g", "", "garbage", "mtllib missing.mtl", "usemtl x", "s off", "v 1e6 0 0", "f 4 4 4"]
PLY_LINES = ["nan 0 0", "1e200 0 0", "inf 0 0", "3 0 1 99", "3 -1 0 1", "3 0 1", "4 0 1 2 3", "0", "", "a b c",
             "255 0 1 2", "3 0 1 2 3", "1e6 0 0", "element face 99", "element vertex 0", "property float w",
             "format binary_little_endian 1.0", "comment x", "end_header"]


def check_mesh_result(mesh) -> None:
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    assert vertices.ndim == 2 and vertices.shape[1] == 3 and len(vertices) > 0
    assert np.isfinite(vertices).all() and np.abs(vertices).max() <= MESH_MAX_MM
    assert faces.ndim == 2 and faces.shape[1] == 3 and len(faces) > 0 and faces.dtype.kind in "iu"
    assert faces.min() >= 0 and faces.max() < len(vertices), f"face indices out of range: {faces.min()}..{faces.max()}"


@st.composite
def mutated_mesh(draw):
    ply = draw(st.booleans())
    lines = list(VALID_PLY_HEADER + VALID_PLY_BODY) if ply else list(VALID_OBJ)
    pool = (PLY_LINES if ply else OBJ_LINES)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["replace", "insert", "delete", "faces", "text"]))
        i = draw(st.integers(0, len(lines) - 1)) if lines else 0
        if op == "replace" and lines:
            lines[i] = draw(st.sampled_from(pool))
        elif op == "insert":
            lines.insert(i, draw(st.sampled_from(pool)))
        elif op == "delete" and lines:
            del lines[i]
        elif op == "faces":
            lines = [ln for ln in lines if not (ln.startswith("f ") or (ply and ln.startswith("3 ")))]
        elif op == "text" and lines:
            lines[i] = draw(st.text(alphabet="v f0123456789.-e/n#\t", max_size=12))
    return (".ply" if ply else ".obj"), "\n".join(lines) + "\n"


@fuzz(250)
@given(case=mutated_mesh())
@example(case=(".obj", "\n".join(VALID_OBJ[:4] + ["f 1 2 99"]) + "\n"))
@example(case=(".obj", "\n".join(VALID_OBJ[:4] + ["f -99 1 2"]) + "\n"))
@example(case=(".ply", "\n".join(VALID_PLY_HEADER + VALID_PLY_BODY[:4] + ["3 0 1 99"] * 4) + "\n"))
def test_mesh_text_mutations(folder, case):
    suffix, text = case
    holds_contract(folder, suffix, text, load_mesh, check_mesh_result)


@fuzz(150)
@given(suffix=st.sampled_from([".obj", ".ply", ".stl", ".OBJ"]), raw=raw_bytes)
@example(suffix=".stl", raw=b"\x00" * 80 + (10**6).to_bytes(4, "little"))
@example(suffix=".ply", raw=b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nend_header\n\x00")
def test_mesh_raw_bytes(folder, suffix, raw):
    holds_contract(folder, suffix, raw, load_mesh, check_mesh_result)


def test_valid_meshes_still_load(folder):
    for suffix, lines in ((".obj", VALID_OBJ), (".ply", VALID_PLY_HEADER + VALID_PLY_BODY)):
        path = fresh(folder, suffix)
        path.write_text("\n".join(lines) + "\n")
        mesh = load_mesh(path)
        check_mesh_result(mesh)
        assert len(mesh.vertices) == 4 and len(mesh.faces) == 4


# ============================================================================= target poses JSON
@pytest.fixture(scope="module")
def target_poses_json(tmp_path_factory) -> dict:
    from usdjaw.capture.synthetic.subject import make_subject, write_subject

    out = tmp_path_factory.mktemp("synth")
    write_subject(make_subject("human_a", 600, 0), out)
    return json.loads((out / "extremal_poses.json").read_text())


def _paths(value, prefix=()):
    """Every path (tuple of keys / indices) into a JSON tree, the root included."""
    yield prefix
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _paths(v, prefix + (i,))


def _get(tree, path):
    for key in path:
        tree = tree[key]
    return tree


MIRROR = [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
SCALED = [[2, 0, 0, 0], [0, 2, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]
SHEARED = [[1, 0.3, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
HUGE_T = [[1, 0, 0, 1e300], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]


@st.composite
def mutated_poses(draw, base):
    data = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(data))
        path = draw(st.sampled_from(paths))
        op = draw(st.sampled_from(["delete", "replace", "extra", "duplicate", "transform", "units", "nan"]))
        if op == "delete" and path:
            parent = _get(data, path[:-1])
            del parent[path[-1]]
        elif op == "replace":
            value = copy.deepcopy(draw(replacement_values | json_values))
            if path:
                _get(data, path[:-1])[path[-1]] = value
            else:
                data = value
        elif op == "extra" and isinstance(_get(data, path), dict):
            _get(data, path)[draw(st.sampled_from(["extra", "sliders", "transform", "chin", "landmarks", "name"]))] = (
                copy.deepcopy(draw(replacement_values)))
        elif op == "duplicate" and isinstance(data, dict) and isinstance(data.get("poses"), list) and data["poses"]:
            data["poses"].append(copy.deepcopy(draw(st.sampled_from(data["poses"]))))
        elif op == "transform" and isinstance(data, dict) and isinstance(data.get("poses"), list) and data["poses"]:
            pose = draw(st.sampled_from(data["poses"]))
            if isinstance(pose, dict):
                # A copy: later steps edit the document in place, and must not edit the shared constants.
                pose["transform"] = copy.deepcopy(draw(st.sampled_from([MIRROR, SCALED, SHEARED, HUGE_T,
                                                                        np.eye(4).tolist(),
                                                                        sum(np.eye(4).tolist(), [])])))
                if draw(st.booleans()):
                    pose.pop("landmarks", None)
        elif op == "units" and isinstance(data, dict):
            data["units"] = draw(st.sampled_from(UNIT_VARIANTS))
        elif op == "nan" and path and isinstance(_get(data, path), (int, float)) and not isinstance(_get(data, path), bool):
            _get(data, path[:-1])[path[-1]] = draw(st.sampled_from([float("nan"), float("inf"), 1e308, 10**400, -1e300]))
    return data


def check_poses_result(out) -> None:
    assert isinstance(out.poses, list)
    for pose in out.poses:
        assert isinstance(pose.name, str) and pose.name
        assert pose.chin.shape == (3,) and np.isfinite(pose.chin).all()
        if pose.transform is not None:
            assert pose.transform.shape == (4, 4) and np.isfinite(pose.transform).all()
            assert rigidity_error(pose.transform) <= 1e-4
        if pose.sliders is not None:
            assert pose.sliders.shape == (3,) and np.all((pose.sliders >= 0) & (pose.sliders <= 1))
    if out.landmarks is not None:
        check_landmarks_result(out.landmarks)


def test_valid_target_poses_still_load(folder, target_poses_json):
    path = fresh(folder, ".json")
    path.write_text(json.dumps(target_poses_json))
    out = load_target_poses(path)
    check_poses_result(out)
    assert len(out.poses) == len(target_poses_json["poses"])


@fuzz(400)
@given(data=st.data())
def test_target_poses_mutations(folder, target_poses_json, data):
    mutated = data.draw(mutated_poses(target_poses_json))
    holds_contract(folder, ".json", json.dumps(mutated), load_target_poses, check_poses_result)


@fuzz(150)
@given(value=json_values | raw_bytes)
def test_target_poses_any_value(folder, value):
    holds_contract(folder, ".json", value if isinstance(value, bytes) else json.dumps(value).encode(), load_target_poses, check_poses_result)


# ============================================================================= USD JawRig attributes
from pxr import Gf, Sdf, Usd, UsdGeom, Vt  # noqa: E402

from usdjaw.author import rig_prim as rp  # noqa: E402
from usdjaw.author.character import RIG_PATH  # noqa: E402
from usdjaw.author.rig_files import load_rig  # noqa: E402
from usdjaw.author.validate import has_errors, validate_file  # noqa: E402

RIG_ARRAYS = {rp.POSTERIOR: Vt.Vec3dArray, rp.ANTERIOR: Vt.Vec3dArray, rp.MIDDLE: Vt.Vec3dArray,
              rp.CENTERS: Vt.Vec3dArray, rp.SIGMAS: Vt.DoubleArray, rp.WEIGHTS: Vt.DoubleArray}
RIG_ATTRIBUTES = [rp.VERSION, rp.FRAME, rp.REFERENCE_POINT, rp.RESOLUTION, *RIG_ARRAYS]
WRONG_TYPES = [Sdf.ValueTypeNames.Double, Sdf.ValueTypeNames.Float3Array, Sdf.ValueTypeNames.String,
               Sdf.ValueTypeNames.Int, Sdf.ValueTypeNames.Matrix4dArray, Sdf.ValueTypeNames.Double3]
ENTRY_VALUES = [np.nan, np.inf, -np.inf, 0.0, -1.0, 1e300, 1e308, -1e308, 1e-300, 1e10]


@pytest.fixture(scope="module")
def rig_asset(tmp_path_factory) -> Path:
    return fx.write_test_character(tmp_path_factory.mktemp("rig"))


def _mutate_rig(stage: Usd.Stage, draw) -> list[str]:
    """Apply 1-3 random edits to the JawRig prim; return the names of what was edited."""
    prim = stage.GetPrimAtPath(RIG_PATH)
    edited = []
    for _ in range(draw(st.integers(1, 3))):
        name = draw(st.sampled_from(RIG_ATTRIBUTES))
        op = draw(st.sampled_from(["delete", "type", "length", "entry", "scale", "value", "units"]))
        attr = prim.GetAttribute(name)
        if op == "units":
            edited.append("metersPerUnit")
            value = draw(st.sampled_from([0.0, -0.001, float("nan"), float("inf"), 1e-300, 1e300, 0.01, 1.0]))
            stage.GetRootLayer().pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, value)
            continue
        edited.append(name)
        if op == "delete":
            prim.RemoveProperty(name)
        elif op == "type":
            prim.RemoveProperty(name)
            spec = stage.GetRootLayer().GetPrimAtPath(RIG_PATH)
            Sdf.AttributeSpec(spec, name, draw(st.sampled_from(WRONG_TYPES)))
        elif name in RIG_ARRAYS and op == "length":
            values = np.array(attr.Get() if attr.Get() is not None else [], dtype=np.float64)
            keep = draw(st.sampled_from([0, 1, 2, 5, 6, 7, 29, 30, 31, 1000]))
            values = np.resize(values, (keep,) + values.shape[1:]) if values.size else np.zeros((keep,) + ((3,) if RIG_ARRAYS[name] is Vt.Vec3dArray else ()))
            attr.Set(RIG_ARRAYS[name].FromNumpy(np.ascontiguousarray(values)))
        elif name in RIG_ARRAYS and op in ("entry", "scale"):
            values = np.array(attr.Get() if attr.Get() is not None else [], dtype=np.float64)
            if values.size:
                if op == "entry":
                    values.reshape(-1)[draw(st.integers(0, values.size - 1))] = draw(st.sampled_from(ENTRY_VALUES))
                else:
                    values *= draw(st.sampled_from([0.0, -1.0, 1e-6, 1e6, 1e300]))
                attr.Set(RIG_ARRAYS[name].FromNumpy(np.ascontiguousarray(values)))
        elif name == rp.FRAME and op in ("entry", "scale", "value"):
            m = np.array(attr.Get(), dtype=np.float64)
            if op == "entry":
                m[draw(st.integers(0, 3)), draw(st.integers(0, 3))] = draw(st.sampled_from(ENTRY_VALUES))
            elif op == "scale":
                m[:3, :3] *= draw(st.sampled_from([0.0, -1.0, 1.001, 2.0]))
            else:
                m[3, :3] = draw(st.sampled_from(ENTRY_VALUES))
            attr.Set(Gf.Matrix4d(m.tolist()))
        elif name == rp.REFERENCE_POINT and op in ("entry", "scale", "value"):
            attr.Set(Gf.Vec3d(*[draw(st.sampled_from([*ENTRY_VALUES, 80.0])) for _ in range(3)]))
        elif name == rp.RESOLUTION and op in ("entry", "scale", "value", "length"):
            attr.Set(Gf.Vec2i(draw(st.sampled_from([-1, 0, 1, 2, 4, 5, 6, 2**31 - 1])),
                              draw(st.sampled_from([-1, 0, 1, 2, 4, 5, 6, 2**31 - 1]))))
        elif name == rp.VERSION:
            attr.Set(draw(st.sampled_from([0, 1, 2, -1, 2**31 - 1])))
    return edited


def _check_rig_contract(path: Path, edited: list[str] | None) -> bool:
    """load_rig refuses with a UsdjawError naming the file (and an edited attribute) or poses finitely; validate agrees."""
    try:
        rig = load_rig(path)
    except UsdjawError as exc:
        message = str(exc)
        assert str(path) in message, message
        if edited:
            assert any(name in message for name in edited) or "JawRig" in message, message
        refused = True
    else:
        refused = False
        sliders = np.random.default_rng(0).uniform(0.0, 1.0, size=(64, 3))
        with np.errstate(all="ignore"):
            poses = rig.pose_from_sliders(sliders)
        assert np.isfinite(poses).all(), "a rig load_rig accepted poses NaN"
        assert np.max(rigidity_error(poses)) <= RIGID_TOLERANCE
    try:
        issues = validate_file(path)
    except UsdjawError as exc:
        assert str(path) in str(exc), str(exc)
        flagged = True
    else:
        # usdjaw:placement weighs the rig against its character's mandible, which load_rig does not read
        # (a rig file is loadable on its own): it is checked in tests/test_attach.py, not part of this contract.
        flagged = has_errors([i for i in issues if i.rule != "usdjaw:placement"])
    assert flagged == refused, f"validate {'flags' if flagged else 'passes'} a rig load_rig {'refuses' if refused else 'loads'}: {issues if not refused else ''}"
    return refused


@fuzz(150)
@given(data=st.data())
def test_rig_prim_mutations(folder, rig_asset, data):
    layer = Sdf.Layer.OpenAsAnonymous(str(rig_asset))
    stage = Usd.Stage.Open(layer)
    edited = _mutate_rig(stage, data.draw)
    path = fresh(folder, ".usda")
    layer.Export(str(path))
    _check_rig_contract(path, edited)


def test_unedited_rig_loads_and_validates(folder, rig_asset):
    assert _check_rig_contract(rig_asset, None) is False


@pytest.fixture(scope="module")
def rig_text(rig_asset) -> list[str]:
    layer = Sdf.Layer.OpenAsAnonymous(str(rig_asset))
    stage = Usd.Stage.Open(layer)
    # Keep the rig prim only: the text edits then hit its attributes, not the meshes.
    for child in stage.GetPrimAtPath(RIG_PATH).GetParent().GetChildren():
        if child.GetPath() != RIG_PATH:
            stage.RemovePrim(child.GetPath())
    for rel in (rp.SKELETON, rp.MANDIBLE):
        stage.GetPrimAtPath(RIG_PATH).GetRelationship(rel).ClearTargets(True)
    return layer.ExportToString().splitlines()


TEXT_TOKENS = ["nan", "inf", "-inf", "1e999", "0", "-1", "1e308", "(", ")", "[", "]", ",", "", "double", "\"x\"",
               "matrix4d", "point3d[]", "int2", "uniform", "@x.usda@", "None"]


@pytest.mark.slow
@fuzz(120)
@given(data=st.data())
def test_rig_usda_text_edits(folder, rig_text, data):
    lines = list(rig_text)
    rig_lines = [i for i, line in enumerate(lines) if "jaw:" in line]
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.sampled_from(rig_lines))
        op = data.draw(st.sampled_from(["delete", "token", "truncate", "duplicate"]))
        if op == "delete":
            lines[i] = ""
        elif op == "token":
            words = lines[i].replace(",", " , ").replace("(", " ( ").replace(")", " ) ").split()
            if words:
                words[data.draw(st.integers(0, len(words) - 1))] = data.draw(st.sampled_from(TEXT_TOKENS))
                lines[i] = " ".join(words)
        elif op == "truncate":
            lines[i] = lines[i][: data.draw(st.integers(0, max(len(lines[i]) - 1, 0)))]
        elif op == "duplicate":
            lines.insert(i, lines[i])
    path = fresh(folder, ".usda")
    path.write_text("\n".join(lines) + "\n")
    _check_rig_contract(path, None)
