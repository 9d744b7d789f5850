"""Drive the inspector's page in headless Chromium: the browser tests', ``benchmarks/inspector.py``'s
and ``benchmarks/screenshots.py``'s helper.

Needs Debian's ``chromium`` and Python ``playwright`` (``pip install 'uns-pose[test]'`` with
``PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1``; the system browser is used)."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHROMIUM = Path(os.environ.get("UNS_POSE_CHROMIUM", "/usr/lib/chromium/chromium"))
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader")


def free_port() -> int:
    """A port nothing listens on now (to serve the page on in tests and benchmarks)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def chromium(viewport=(1280, 800)):
    """A persistent headless Chromium context (WebGL through SwiftShader) with a throw-away profile."""
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="uns_pose_chromium_") as home:
        os.environ["XDG_CONFIG_HOME"], os.environ["XDG_CACHE_HOME"] = f"{home}/config", f"{home}/cache"
        with sync_playwright() as p:
            context = p.chromium.launch_persistent_context(f"{home}/profile", executable_path=str(CHROMIUM), headless=True,
                                                           args=list(FLAGS), viewport={"width": viewport[0], "height": viewport[1]})
            try:
                yield context
            finally:
                context.close()


def open_page(context, url: str, timeout_ms: int = 60_000):
    """A new tab on the inspector, returned once its controls are there."""
    page = context.new_page()
    page.goto(url)
    page.wait_for_selector("canvas", timeout=timeout_ms)
    page.get_by_text("Use as reference").wait_for(timeout=timeout_ms)
    return page


def slider_box(page, label: str):
    """The number box beside a slider (typing there + Enter is an edit; arrow keys would orbit the camera)."""
    return page.locator(f"xpath=//*[normalize-space(text())='{label}']/ancestor::*[.//input[@type='text']][1]//input[@type='text']").first


def set_slider(page, label: str, value) -> None:
    box = slider_box(page, label)
    box.fill(str(value))
    box.press("Enter")


def choose(page, label: str, option: str) -> None:
    """Pick ``option`` in the dropdown labelled ``label``."""
    page.locator(f"xpath=//*[normalize-space(text())='{label}']/ancestor::*[.//input[not(@type='hidden')]][1]"
                 "//input[not(@type='hidden')]").first.click()
    page.get_by_role("option", name=option, exact=True).click()


def show_view(page, name: str) -> None:
    """Click the "View" switch's ``name`` button ("Alignment" or "Pose")."""
    page.get_by_role("button", name=name, exact=True).click()


def launch_viewer(arguments: list[str], port: int, cwd: Path | None = None) -> tuple[subprocess.Popen, float, str]:
    """Start ``python -m viewer ARGUMENTS --port PORT`` in ``cwd``; return the process, the seconds
    until it printed its URL, and its output so far (raises SystemExit with that output if it exits first)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "viewer", *arguments, "--port", str(port)], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if "http://" in line and "inspector" in line:
            return proc, time.perf_counter() - t0, "".join(lines)
    raise SystemExit(f"viewer exited without serving:\n{''.join(lines)}")


def wait_for_line(proc: subprocess.Popen, text: str) -> str:
    """Read the viewer's output until a line contains ``text`` (e.g. the background training's end);
    returns what it read, that line included."""
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if text in line:
            return "".join(lines)
    raise SystemExit(f"viewer exited before printing {text!r}:\n{''.join(lines)}")


def wait_until_ready(proc: subprocess.Popen) -> str:
    """Read the viewer's output until its inspector is in the page (the stages behind the page are
    done, :data:`viewer.app.READY_LINE`); returns what it printed meanwhile ("training the ..." when
    the pose model now trains behind the page)."""
    from viewer.app import READY_LINE

    return wait_for_line(proc, READY_LINE)
