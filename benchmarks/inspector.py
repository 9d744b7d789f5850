"""Inspector benchmark: launch times (first launch runs prepare -> align, serves the page and trains the pose model behind it; warm launch
loads the caches) and what a user waits for in the page, measured in headless Chromium.

    python benchmarks/inspector.py [--category car] [--data sample_data] [--out /tmp/uns_pose_viewer_bench] [--repeats 20]

"first launch" uses a fresh OUT (deleted first) unless --keep-out; both launches are timed from
process start to the printed URL. In the page: from pressing Enter in a slider's number box to
the loss text showing the new value (the meshes, lines and text are sent in one atomic update,
so the text is the last thing to change), median and max over --repeats edits, for an alpha/tau
re-score and for a re-sample of the RANSAC hypotheses (a new seed); selecting another video; and
selecting a test image in the pose view until its score shows (one pose estimate).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import time
from pathlib import Path

from uns_pose.layout import CategoryLayout, DataLayout
from viewer.headless import choose, chromium, free_port, launch_viewer, open_page, set_slider, show_view, wait_for_line, wait_until_ready

REPO = Path(__file__).resolve().parents[1]


def launch(args, port: int) -> tuple[subprocess.Popen, float, str]:
    return launch_viewer(["--category", args.category, "--data", str(args.data), "--out", str(args.out), "--features", args.features],
                         port, cwd=REPO)


def wait_text(page, text: str, timeout: float = 120.0) -> float:
    t0 = time.perf_counter()
    page.get_by_text(text, exact=False).first.wait_for(timeout=timeout * 1000)
    return time.perf_counter() - t0


def timed_edits(page, label: str, values, expect) -> list[float]:
    out = []
    for v in values:
        t0 = time.perf_counter()
        set_slider(page, label, v)
        wait_text(page, expect(v))
        out.append(time.perf_counter() - t0)
    return out


def row(name: str, times: list[float]) -> str:
    return f"| {name} | {len(times)} | {1000 * statistics.median(times):.0f} | {1000 * max(times):.0f} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--category", default="car")
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--out", type=Path, default=Path("/tmp/uns_pose_viewer_bench"))
    parser.add_argument("--features", default="auto")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--keep-out", action="store_true", help="do not delete OUT first (the first launch is then warm too)")
    args = parser.parse_args()
    if not args.keep_out and args.out.exists():
        shutil.rmtree(args.out)

    t0 = time.perf_counter()
    proc, first, _ = launch(args, free_port())
    out = wait_until_ready(proc)  # the stages behind the served page
    ready = time.perf_counter() - t0
    trained = None
    if "training the" in out:  # the pose model trains behind the served page: wait for it
        wait_for_line(proc, "trained the")
        trained = time.perf_counter() - t0
    proc.kill()
    proc.wait()
    port = free_port()
    proc, warm, _ = launch(args, port)
    wait_until_ready(proc)
    print("| launch | seconds to the URL |\n|---|---|")
    print(f"| first ({'cached' if args.keep_out else 'empty OUT'}): the page served | {first:.1f} |")
    print(f"| first: the alignment view in the page ({'cached' if args.keep_out else 'prepare, align behind the page'}) | {ready:.1f} |")
    if trained is not None:
        print(f"| first, until the pose model trained behind the page was saved | {trained:.1f} |")
    print(f"| warm (caches) | {warm:.1f} |\n")
    summary = json.loads(CategoryLayout(args.out, args.category).alignment_summary.read_text())
    sequences, reference = sorted(summary["failure_score"]), summary["reference"]
    images = sorted(p.name for p in DataLayout(args.data).wild_images(args.category).glob("*.jpg"))
    try:
        with chromium() as context:
            t0 = time.perf_counter()
            page = open_page(context, f"http://127.0.0.1:{port}")
            load = time.perf_counter() - t0
            alphas = [round(0.05 * (i % 19) + 0.05, 2) for i in range(args.repeats)]
            alpha = timed_edits(page, "alpha", alphas, lambda v: f"alpha {v:g},")
            seeds = [1 + i % 20 for i in range(args.repeats)]
            resample = timed_edits(page, "seed", seeds, lambda v: f"seed {v},")
            select = []
            for name in [s for s in sequences if s != reference][: args.repeats]:
                t0 = time.perf_counter()
                choose(page, "Video (worst first)", name)
                wait_text(page, f"{name} -> {reference}")
                select.append(time.perf_counter() - t0)
            show_view(page, "Pose")
            pose = []
            for name in images[1 : args.repeats + 1]:  # the first one is estimated at launch
                t0 = time.perf_counter()
                choose(page, "Test image", name)
                page.locator(f"text=/{name}: (score|no .* found)/").first.wait_for(timeout=120_000)
                pose.append(time.perf_counter() - t0)
            print("| in the page | n | median (ms) | max (ms) |\n|---|---|---|---|")
            print(f"| page load to controls | 1 | {1000 * load:.0f} | {1000 * load:.0f} |")
            print(row("alpha edit -> re-scored scene", alpha))
            print(row("seed edit -> re-sampled RANSAC scene", resample))
            print(row("select video -> new pair shown", select))
            print(row("select test image -> pose overlay shown", pose))
    finally:
        proc.kill()
        proc.wait()


if __name__ == "__main__":
    main()
