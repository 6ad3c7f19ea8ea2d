"""Headless Chromium through Playwright: the browser of ``--screenshot`` (and of the tests).

Playwright cannot download its own browser builds everywhere, so this
launches the system's Chromium (Debian's ``chromium`` package, found on
``PATH``) with its ``executable_path``. WebGL runs on SwiftShader, the
software renderer Chromium ships, since a headless machine has no GPU.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

from usdjaw.errors import InputError

__all__ = ["CHROMIUM_ARGS", "VIEWPORT", "chromium_path", "open_browser", "open_page", "wait_for_scene", "screenshot"]

#: Software WebGL: headless Chromium refuses WebGL on SwiftShader unless told it may use it.
CHROMIUM_ARGS = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist")

#: Page size of screenshots and tests, CSS pixels.
VIEWPORT = {"width": 1280, "height": 800}

#: Hidden in screenshots: viser's notice that WebGL runs in software (always true headless).
_HIDE_NOTICES = ".mantine-Notifications-root { display: none !important; }"


def chromium_path() -> str:
    """The Chromium executable: ``$USDJAW_CHROMIUM``, else ``chromium`` or ``chromium-browser`` on PATH.

    Raises
    ------
    InputError
        When none is installed, saying how to install one.
    """
    for candidate in (os.environ.get("USDJAW_CHROMIUM"), "chromium", "chromium-browser"):
        if candidate and shutil.which(candidate):
            return shutil.which(candidate)
    raise InputError("no Chromium found for the headless view; install it (Debian: apt-get install chromium) "
                     "or set USDJAW_CHROMIUM to its executable")


@contextlib.contextmanager
def open_browser() -> Iterator[object]:
    """A headless Chromium (a Playwright ``Browser``), closed on exit.

    Raises
    ------
    InputError
        When Playwright is not installed (``pip install "usdjaw[view]"``) or no Chromium is found.
    """
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise InputError('the headless view needs Playwright: pip install "usdjaw[view]"') from None
    executable = chromium_path()
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, args=list(CHROMIUM_ARGS))
        try:
            yield browser
        finally:
            browser.close()


#: Seconds any one browser step may take. Software WebGL is slow: on 2 shared cores at load 10 the first
#: screenshot (shaders compiled, the meshes drawn) took 44 s and later ones 2-5 s.
TIMEOUT_S = 180.0


def open_page(browser, url: str, timeout_s: float = TIMEOUT_S):
    """A page of ``VIEWPORT`` size on ``url``, once viser's canvas is there."""
    page = browser.new_page(viewport=VIEWPORT)
    page.set_default_timeout(timeout_s * 1000)
    page.goto(url, timeout=timeout_s * 1000)
    page.wait_for_selector("canvas", timeout=timeout_s * 1000)
    page.add_style_tag(content=_HIDE_NOTICES)
    return page


def wait_for_scene(page, settle_s: float = 1.0, timeout_s: float = TIMEOUT_S) -> bytes:
    """Wait until two screenshots ``settle_s`` apart are the same (meshes arrived, the camera stopped).

    Returns the last screenshot (PNG bytes).
    """
    deadline = time.monotonic() + timeout_s
    last = page.screenshot()
    while True:
        time.sleep(settle_s)
        shot = page.screenshot()
        if shot == last or time.monotonic() > deadline:
            return shot
        last = shot


def screenshot(url: str, output: Path, before=None) -> None:
    """Render ``url`` in headless Chromium and write a PNG of the whole page to ``output``.

    Parameters
    ----------
    url : str
    output : Path
        Written as given (call inside :func:`usdjaw.io.atomic.atomic_outputs`).
    before : callable, optional
        Called with the page once the scene has settled, before the final screenshot.
    """
    with open_browser() as browser:
        page = open_page(browser, url)
        wait_for_scene(page)
        if before is not None:
            before(page)
            wait_for_scene(page)
        Path(output).write_bytes(page.screenshot())
