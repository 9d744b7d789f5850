"""The inspector's screenshots for the README and docs/inspector.md, taken in headless Chromium at
1280x900 from a real launch so they stay current:

    python benchmarks/screenshots.py [--category car] [--data sample_data] [--out /tmp/uns_pose_screenshots] [--to docs/images]

Launches ``python -m viewer`` on OUT (kept between runs, so a second run reuses the caches) and saves:

- ``pose_training.png`` (when the model is not trained yet): the Pose view while it trains, once the
  first held-out check has drawn the model's current poses;
- ``alignment.png``: the alignment view on the worst video, in the videos' own colours;
- ``alignment_flip.png``: the first video that, solved with geometry alone (alpha = 0), comes out
  turned by more than 150 degrees against its labels, as the inspector shows such a flip;
- ``pose.png``: the Pose view after training, on the first test image the model finds its object in.

Prints the paths and the seconds each step took.
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path

from uns_pose.layout import CategoryLayout, DataLayout
from viewer.headless import choose, chromium, free_port, launch_viewer, open_page, set_slider, show_view, wait_for_line, wait_until_ready

REPO = Path(__file__).resolve().parents[1]

VIEWPORT = (1280, 900)
SHOWN_ERROR = re.compile(r"shown here \(this pair solved directly\) ([0-9.]+) deg")


def settle(page, ms: int = 3000) -> None:
    """Give the scene's meshes (GLBs) a moment to reach WebGL after the text that announced them,
    with the mouse off the controls (no tooltip in the picture)."""
    page.mouse.move(VIEWPORT[0] // 2, VIEWPORT[1] - 5)
    page.wait_for_timeout(ms)


def shown_error(page) -> float | None:
    """The page's GT error of the pair on screen, None without labels."""
    found = SHOWN_ERROR.search(page.locator("body").inner_text())
    return None if found is None else float(found.group(1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--category", default="car")
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--out", type=Path, default=Path("/tmp/uns_pose_screenshots"))
    parser.add_argument("--features", default="auto")
    parser.add_argument("--to", type=Path, default=REPO / "docs" / "images", help="folder the PNGs are written to")
    args = parser.parse_args()
    args.to.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    proc, served, out = launch_viewer(["--category", args.category, "--data", str(args.data), "--out", str(args.out),
                                       "--features", args.features], port := free_port(), cwd=REPO)
    print(f"served after {served:.1f} s")
    written = []
    try:
        if not CategoryLayout(args.out, args.category).alignment_summary.is_file():  # a cold OUT: the page shows the stages first
            with chromium(viewport=VIEWPORT) as context:
                page = context.new_page()
                page.goto(f"http://127.0.0.1:{port}")
                page.get_by_text("neural meshes 3/", exact=False).first.wait_for(timeout=600_000)
                _close_toast(page)
                written.append(_shoot(page, args.to / "preparing.png", t0))
        out += wait_until_ready(proc)
        print(f"the alignment view in the page after {time.perf_counter() - t0:.1f} s")
        with chromium(viewport=VIEWPORT) as context:
            page = _open(context, port)
            if "training the" in out:
                show_view(page, "Pose")
                page.get_by_text("after epoch", exact=False).first.wait_for(timeout=3_600_000)
                settle(page)
                written.append(_shoot(page, args.to / "pose_training.png", t0))
                show_view(page, "Alignment")
            page.get_by_text("RANSAC +", exact=False).first.wait_for(timeout=300_000)
            choose(page, "Vertex colours", "video colour")
            page.get_by_text("each vertex's mean colour", exact=False).first.wait_for(timeout=300_000)
            settle(page)
            written.append(_shoot(page, args.to / "alignment.png", t0))
            flip = _shoot_a_flip(page, args.to / "alignment_flip.png", t0)
            written += [flip] if flip else []
        # The page is closed while the model trains: software WebGL would take a core all the while.
        if "training the" in out:
            wait_for_line(proc, "trained the")
            print(f"pose model trained behind the page after {time.perf_counter() - t0:.1f} s")
        with chromium(viewport=VIEWPORT) as context:
            page = _open(context, port)
            show_view(page, "Pose")
            # The first test image the model finds its object in (the page says "no car found" of the others).
            for name in sorted(p.name for p in DataLayout(args.data).wild_images(args.category).glob("*.jpg"))[:8]:
                choose(page, "Test image", name)
                page.locator(f"text=/{re.escape(name)}: (score|no .* found)/").first.wait_for(timeout=300_000)
                if page.get_by_text(f"{name}: score", exact=False).count():
                    break
            settle(page)
            written.append(_shoot(page, args.to / "pose.png", t0))
        print(f"wrote {', '.join(map(str, written))} after {time.perf_counter() - t0:.1f} s")
    finally:
        proc.kill()
        proc.wait()


def _open(context, port: int):
    """The inspector in a new tab, without headless Chromium's "software WebGL" toast."""
    page = open_page(context, f"http://127.0.0.1:{port}")
    _close_toast(page)
    return page


def _close_toast(page) -> None:
    """Close headless Chromium's "software WebGL" notification, and let it fade out."""
    close = page.locator(".mantine-Notification-root button")
    if close.count():
        close.first.click()
        page.wait_for_timeout(1500)


def _shoot(page, path: Path, t0: float) -> Path:
    page.screenshot(path=str(path))
    print(f"{path} after {time.perf_counter() - t0:.1f} s")
    return path


def _shoot_a_flip(page, path: Path, t0: float) -> Path | None:
    """With alpha = 0 (geometry alone), the first video whose pair comes out more than 150 degrees
    off its labels, photographed; None when none does."""
    set_slider(page, "alpha", 0)
    page.get_by_text("alpha 0,", exact=False).first.wait_for(timeout=300_000)
    dropdown = page.locator("xpath=//*[normalize-space(text())='Video (worst first)']/ancestor::*[.//input][1]//input").first
    for name in _video_options(page, dropdown):
        choose(page, "Video (worst first)", name)
        page.get_by_text(f"{name} -> ", exact=False).first.wait_for(timeout=300_000)
        page.wait_for_timeout(500)
        error = shown_error(page)
        if error is not None and error > 150:
            _click_checkbox(page, "Camera frustums")  # off: the meshes' colours and the crossing lines in full view
            settle(page)
            print(f"{name} solved with alpha = 0 is {error:.1f} deg off its labels")
            return _shoot(page, path, t0)
    print("no video comes out flipped with alpha = 0: no flip photographed")
    return None


def _click_checkbox(page, label: str) -> None:
    page.locator(f"xpath=//*[normalize-space(text())='{label}']/ancestor::*[.//input[@type='checkbox']][1]"
                 "//input[@type='checkbox']").first.click()


def _video_options(page, dropdown) -> list[str]:
    """The names the video dropdown offers, worst failure score first."""
    dropdown.click()
    names = page.get_by_role("option").all_inner_texts()
    page.keyboard.press("Escape")
    return [n.strip() for n in names if n.strip()]


if __name__ == "__main__":
    main()
