"""Drive the inspector's page in headless Chromium: a helper of the browser tests and of
``benchmarks/inspector.py`` (not part of the installed package).

Needs Debian's ``chromium`` and Python ``playwright`` (installed with
``PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1``; the system browser is used)."""

from __future__ import annotations

import contextlib
import os
import socket
import tempfile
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
