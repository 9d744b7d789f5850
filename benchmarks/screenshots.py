"""The README's screenshots of the inspector's two views, taken in headless Chromium from a real
launch so they stay current:

    python benchmarks/screenshots.py [--category car] [--data sample_data] [--out /tmp/uns_pose_screenshots] [--to docs/images]

Launches ``python -m viewer`` on OUT (kept between runs, so a second run reuses the caches; a
first run waits for the pose model that trains behind the page), opens the page at 1400x900,
waits until the alignment scene has drawn, saves ``alignment.png``, switches to the Pose view,
picks the first test image, waits for its pose, and saves ``pose.png``. Prints the paths and the
seconds each step took.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from uns_pose.layout import DataLayout
from viewer.headless import choose, chromium, free_port, launch_viewer, open_page, show_view, wait_for_line

REPO = Path(__file__).resolve().parents[1]

VIEWPORT = (1400, 900)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--category", default="car")
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--out", type=Path, default=Path("/tmp/uns_pose_screenshots"))
    parser.add_argument("--features", default="auto")
    parser.add_argument("--to", type=Path, default=REPO / "docs" / "images", help="folder the two PNGs are written to")
    args = parser.parse_args()
    args.to.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    proc, served, out = launch_viewer(["--category", args.category, "--data", str(args.data), "--out", str(args.out),
                                       "--features", args.features], port := free_port(), cwd=REPO)
    print(f"served after {served:.1f} s")
    try:
        if "training the" in out:
            wait_for_line(proc, "trained the")
            print(f"pose model trained behind the page after {time.perf_counter() - t0:.1f} s")
        with chromium(viewport=VIEWPORT) as context:
            page = open_page(context, f"http://127.0.0.1:{port}")
            close = page.locator(".mantine-Notification-root button")  # headless Chromium's "software WebGL" toast
            if close.count():
                close.first.click()
            # The alignment scene has drawn when its loss line and the scene labels are there; give the
            # meshes' GLBs a moment to reach WebGL after the text.
            page.get_by_text("RANSAC +", exact=False).first.wait_for(timeout=300_000)
            page.wait_for_timeout(3000)
            page.screenshot(path=str(args.to / "alignment.png"))
            show_view(page, "Pose")
            images = sorted(p.name for p in DataLayout(args.data).wild_images(args.category).glob("*.jpg"))
            if images:
                choose(page, "Test image", images[min(1, len(images) - 1)])
                page.locator("text=/: (score|no .* found)/").first.wait_for(timeout=300_000)
                page.wait_for_timeout(3000)
            page.screenshot(path=str(args.to / "pose.png"))
        print(f"wrote {args.to / 'alignment.png'} and {args.to / 'pose.png'} after {time.perf_counter() - t0:.1f} s")
    finally:
        proc.kill()
        proc.wait()


if __name__ == "__main__":
    main()
