"""End to end in headless Chromium (Debian's ``chromium`` + Python playwright): what a user does in
the page, checked against the page and the app's state. Skips when no Chromium is installed."""

from __future__ import annotations

import io
import os
import time

import numpy as np
import pytest

from tests.viewer.conftest import wait_for
from viewer.headless import CHROMIUM, choose, chromium, open_page, set_slider, show_view, slider_box

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.is_file():
        if os.environ.get("CI") == "true":  # CI installs it (.ci/run); a skip there would hide a broken install
            pytest.fail(f"no Chromium at {CHROMIUM}; .ci/run installs Debian's chromium")
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium, or set UNS_POSE_CHROMIUM)")
    pytest.importorskip("playwright.sync_api")
    with chromium() as context:
        yield context


def scene_pixels(page) -> np.ndarray:
    """(H, W, 3) screenshot of the 3D canvas, the part left of the floating control panel."""
    from PIL import Image

    canvas = page.locator("canvas").first.bounding_box()
    panel = page.locator(".mantine-Paper-root", has=page.get_by_text("View", exact=True)).first.bounding_box()
    shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))
    x0, y0 = int(canvas["x"]), int(canvas["y"])
    x1, y1 = int(min(canvas["x"] + canvas["width"], panel["x"])), int(canvas["y"] + canvas["height"])
    return shot[y0:y1, x0:x1]


def differing(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of pixels of two (H, W, 3) images (or an image and a colour) that clearly differ."""
    return float((np.abs(a.astype(int) - b.astype(int)).sum(-1) > 60).mean())


def settled(shots: list[np.ndarray], frames: int = 3) -> bool:
    """Whether the last ``frames`` screenshots are the same scene (the page has finished redrawing)."""
    return len(shots) >= frames and all(differing(shots[-1], s) < 0.001 for s in shots[-frames:-1])


def newest_client(server):
    """The client handle of the page opened last."""
    return server.get_clients()[max(server.get_clients())]


def on_screen(page, server, points: np.ndarray) -> np.ndarray:
    """(N,) whether world points (N, 3) project inside the newest page's 3D view and left of its
    control panel, from the camera the page reports (viser's camera: OpenCV axes, vertical fov)."""
    import viser

    camera = newest_client(server).camera
    R = viser.transforms.SO3(np.asarray(camera.wxyz)).as_matrix()  # camera -> world
    p = (np.asarray(points, float) - camera.position) @ R
    f = camera.image_height / 2 / np.tan(camera.fov / 2)
    u = f * p[:, 0] / p[:, 2] + camera.image_width / 2
    v = f * p[:, 1] / p[:, 2] + camera.image_height / 2
    panel = page.locator(".mantine-Paper-root", has=page.get_by_text("View", exact=True)).first.bounding_box()
    canvas = page.locator("canvas").first.bounding_box()
    right = (panel["x"] - canvas["x"]) * camera.image_width / canvas["width"]  # the panel floats over the canvas
    return (p[:, 2] > 0) & (u >= 0) & (u < right) & (v >= 0) & (v < camera.image_height)


def drawn(shot: np.ndarray, fraction: float = 0.01) -> bool:
    """Whether more than ``fraction`` of an (H, W, 3) scene screenshot is not background (its median colour)."""
    return differing(shot, np.median(shot.reshape(-1, 3), 0)) > fraction


def test_page_shows_meshes_and_reacts_to_alpha_and_video(served, browser):
    _, app, state, _, url = served
    page = open_page(browser, url)
    shots = []
    # The GLBs have arrived and rendered: >1 % of the view is not background, and the view has stopped
    # changing (the first drawn frame may hold only the meshes that came first).
    assert wait_for(lambda: shots.append(scene_pixels(page)) or (drawn(shots[-1]) and settled(shots)))
    shown = shots[-1]
    show_view(page, "Pose")  # the scene follows the view: the alignment's meshes and cameras go, its controls too
    assert wait_for(lambda: page.get_by_text("Upload an image").is_visible() and not page.get_by_text("Use as reference").is_visible())
    assert wait_for(lambda: shots.append(scene_pixels(page)) or (differing(shown, shots[-1]) > 0.005 and settled(shots)))
    away = differing(shown, shots[-1])  # measured once the pose scene stopped changing, not mid-way through the switch
    show_view(page, "Alignment")  # and back: much closer to the alignment scene than the pose view was (same camera)
    assert wait_for(lambda: page.get_by_text("Use as reference").is_visible() and differing(shown, scene_pixels(page)) < away / 2)

    loss_before = state.result.loss
    set_slider(page, "alpha", 1)
    assert wait_for(lambda: state.alpha == 1.0 and page.get_by_text("alpha 1,", exact=False).count() > 0)
    assert state.result.loss != loss_before

    other = state.reference
    choose(page, "Video (worst first)", other)
    assert wait_for(lambda: state.selected == other and page.get_by_text("is the reference", exact=False).count() > 0)
    page.close()


def test_pose_overlay_appears_and_export_reads_back(served, browser):
    import rerun.chunk as rc

    _, app, state, pose_state, url = served
    page = open_page(browser, url)
    show_view(page, "Pose")
    name = pose_state.order[1]
    choose(page, "Test image", name)
    assert wait_for(lambda: page.get_by_text(f"{name}: score", exact=False).count() > 0
                    or page.get_by_text(f"{name}: no car found", exact=False).count() > 0)
    h, w = pose_state.images[name].image.shape[:2]
    sizes = page.locator("img").evaluate_all("els => els.map(e => [e.naturalHeight, e.naturalWidth])")
    assert [h, w] in sizes, sizes  # the overlay image is in the page at the test image's size
    # The view is framed on the template and the cameras: they are on screen (not a blank view).
    assert wait_for(lambda: drawn(scene_pixels(page), 0.005))
    server, template = app.server, pose_state.checkpoint.template
    assert wait_for(lambda: np.allclose(newest_client(server).camera.look_at, template.center, atol=1e-3 * template.diameter))
    assert app.worker.wait_idle(300)
    labels = app.pose.labels
    assert {name: label.text for name, label in labels.items()} == {
        "forward": "template forward", "up": "template up", "predicted": "predicted camera", "truth": "true camera"}
    # the template, both cameras and every label inside the view, none under the panel
    assert wait_for(lambda: on_screen(page, server, np.stack([template.center, *[label.position for label in labels.values()]])).all())

    show_view(page, "Alignment")
    page.get_by_text("Export rerun recording + meshes + JSON").click()
    assert wait_for(lambda: page.get_by_text("wrote", exact=False).count() > 0)
    rrd = state.layout.exports_dir / f"{state.selected}.rrd"
    summary = rc.RrdReader(rrd).store().summary()
    assert "/alignment/overlay/reference" in summary and "/pose/overlay" in summary
    page.close()


def test_slider_flood_two_tabs_and_a_disconnect(served, browser):
    _, app, state, _, url = served
    first, second = open_page(browser, url), open_page(browser, url)
    # 50 edits a second for 10 s, typed into the page by a script in it: the page keeps answering
    # and the last value wins.
    received = []
    app.alignment.alpha.on_update(lambda event: received.append(event.target.value))
    values = [round(0.01 * (i % 100), 2) for i in range(500)]
    slider_box(first, "alpha").evaluate("""(box, values) => new Promise(done => {
        const setValue = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
        let i = 0;
        const timer = setInterval(() => {
            setValue.call(box, String(values[i]));
            box.dispatchEvent(new Event("input", {bubbles: true}));
            box.dispatchEvent(new KeyboardEvent("keydown", {key: "Enter", bubbles: true}));
            if (++i === values.length) { clearInterval(timer); done(); }
        }, 20);
    })""", values)
    assert app.worker.wait_idle(300)
    assert wait_for(lambda: state.alpha == values[-1])
    assert len(received) > 50, len(received)  # edits did stream to the server (the client itself throttles some)
    # The other tab sees the same state.
    assert wait_for(lambda: second.get_by_text(f"alpha {values[-1]:g},", exact=False).count() > 0)
    # ...and still answers: a view switch shows the pose controls (timings are benchmarks/inspector.py's), in both tabs.
    show_view(first, "Pose")
    first.get_by_text("Upload an image").wait_for(timeout=120_000)
    second.get_by_text("Upload an image").wait_for(timeout=120_000)
    show_view(second, "Alignment")
    # A browser that leaves in the middle of a re-sample does not stop the app.
    set_slider(second, "hypotheses", 2000)
    second.close()
    assert app.worker.wait_idle(300) and state.num_hypotheses == 2000
    third = open_page(browser, url)
    set_slider(third, "seed", 5)
    assert wait_for(lambda: state.seed == 5 and third.get_by_text("2000 RANSAC + 24 geometric hypotheses", exact=False).count() > 0)
    first.close()
    third.close()


def _rss_mb() -> float:
    """Resident memory of this process (the app runs in it), MB."""
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:")) / 1024


_RANDOM_EDITS = """([[alpha, tau], [seconds, seed]]) => { window.soak = new Promise(done => {
    const setValue = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
    let x = seed;
    const random = () => (x = (x * 16807) % 2147483647) / 2147483647;
    const edit = (box, value) => {
        setValue.call(box, String(value));
        box.dispatchEvent(new Event("input", {bubbles: true}));
        box.dispatchEvent(new KeyboardEvent("keydown", {key: "Enter", bubbles: true}));
    };
    const end = Date.now() + 1000 * seconds;
    const timer = setInterval(() => {
        if (random() < 0.5) edit(alpha, Math.round(100 * random()) / 100);
        else edit(tau, Math.round(60 * random() - 30) / 10);
        if (Date.now() > end) { clearInterval(timer); done(); }
    }, 50);
}); }"""


def _start_soak(page, seconds: float, seed: int) -> None:
    """Start random alpha / tau edits in ``page``, 20 a second for ``seconds``; ``window.soak`` ends with them."""
    boxes = [slider_box(page, "alpha").element_handle(), slider_box(page, "log10 tau (3 = uniform)").element_handle()]
    page.evaluate(_RANDOM_EDITS, [boxes, [seconds, seed]])


def test_a_minute_of_random_edits_from_two_tabs_keeps_memory_flat(served, browser):
    import gc

    _, app, state, _, url = served
    first, second = open_page(browser, url), open_page(browser, url)
    for page, seed in ((first, 1), (second, 2)):  # warm-up: first-use allocations are not growth
        _start_soak(page, 5, seed)
    for page in (first, second):
        page.evaluate("() => window.soak")
    assert app.worker.wait_idle(300)
    gc.collect()
    before = _rss_mb()
    received = []
    app.alignment.alpha.on_update(lambda event: received.append(event.target.value))
    # Both tabs edit at once, ten seconds at a time, for at least a minute and until over 100 alpha
    # edits reached the server: a loaded machine fires the page's timers less often.
    rounds, deadline = 0, time.monotonic() + 900
    while rounds < 6 or len(received) <= 100:
        if time.monotonic() > deadline:  # a guard against a page that never answers, not a timing
            pytest.fail(f"only {len(received)} alpha edits reached the server in 15 minutes")
        for page, seed in ((first, 3 + 2 * rounds), (second, 4 + 2 * rounds)):
            _start_soak(page, 10, seed)
        for page in (first, second):
            page.evaluate("() => window.soak")
        rounds += 1
    assert app.worker.wait_idle(300)
    gc.collect()
    growth = _rss_mb() - before
    assert growth < 50, f"RSS grew by {growth:.0f} MB over {rounds * 10} s of edits"
    set_slider(first, "seed", 9)  # and the page still answers
    assert wait_for(lambda: state.seed == 9)
    first.close()
    second.close()


def test_the_scene_legend_and_the_export_notice_are_in_view_at_1400_by_900(served, browser):
    _, app, _, _, url = served
    page = open_page(browser, url)
    page.set_viewport_size({"width": 1400, "height": 900})
    page.get_by_text("Blue frustums: the reference video's cameras", exact=False).first.wait_for(timeout=120_000)
    page.get_by_role("button", name="Export rerun recording + meshes + JSON").click()
    notice = page.get_by_text("wrote", exact=False).first
    notice.wait_for(timeout=300_000)
    box = notice.bounding_box()
    assert box is not None and box["y"] + box["height"] <= 900, box  # visible without scrolling
    # The notice is this page's: a page opened afterwards starts without it, and this one keeps it.
    later = open_page(browser, url)
    assert app.worker.wait_idle(300)
    assert later.get_by_text("wrote", exact=False).count() == 0
    assert page.get_by_text("wrote", exact=False).count() == 1
    later.close()
    page.close()
    page.close()


def test_the_meshes_are_labelled_and_the_colour_legend_follows_tau(served, browser):
    _, app, state, _, url = served
    page = open_page(browser, url)
    choose(page, "Video (worst first)", state.order[0])
    assert wait_for(lambda: page.get_by_text(f"{state.order[0]} -> {state.reference}", exact=False).count() > 0)
    # The scene's own labels name the two meshes (WebGL text: read from the scene, not the DOM).
    assert app.worker.wait_idle(300)
    assert {role: label.text for role, label in app.alignment.labels.items()} == {
        "reference": f"reference: {state.reference}", "source": f"source: {state.order[0]}",
        "overlay": "overlay: reference = grey wire, source = solid"}
    # At tau = inf the page opens on the videos' own colours; the weights' legend follows tau.
    assert wait_for(lambda: page.get_by_text("each vertex's mean colour in its video's frames", exact=False).is_visible())
    choose(page, "Vertex colours", "appearance weight")
    set_slider(page, "log10 tau (3 = uniform)", 3)
    assert wait_for(lambda: page.get_by_text("uniform weights (tau = inf)", exact=False).is_visible())
    set_slider(page, "log10 tau (3 = uniform)", 0)
    assert wait_for(lambda: page.get_by_text("log scale: 1e-3 blue", exact=False).is_visible()
                    and page.get_by_text("uniform weights (tau = inf)", exact=False).count() == 0)
    page.close()


def test_at_1280_by_900_the_labels_sit_in_view_and_the_colour_bar_needs_no_scrolling(served, browser):
    server, app, state, _, url = served
    page = open_page(browser, url)
    page.set_viewport_size({"width": 1280, "height": 900})
    choose(page, "Video (worst first)", state.order[0])
    assert wait_for(lambda: page.get_by_text(f"{state.order[0]} -> {state.reference}", exact=False).count() > 0)
    assert app.worker.wait_idle(300)
    labels = app.alignment.labels
    assert set(labels) == {"reference", "source", "overlay"}
    # every copy's label is in the 3D view and left of the control panel, at the page's first view
    assert wait_for(lambda: on_screen(page, server, np.stack([label.position for label in labels.values()])).all())
    choose(page, "Vertex colours", "appearance weight")
    set_slider(page, "log10 tau (3 = uniform)", 0)
    assert wait_for(lambda: app.alignment.colour_bar.visible and page.get_by_text("log scale: 1e-3 blue", exact=False).is_visible())
    def bar_bottoms() -> list[float]:  # an image's natural size is known once it has loaded: wait for it
        return page.locator("img").evaluate_all(
            "els => els.filter(e => e.naturalWidth === 256 && e.naturalHeight === 44).map(e => e.getBoundingClientRect().bottom)")

    assert wait_for(lambda: len(bar_bottoms()) == 1)
    bar = bar_bottoms()
    assert 0 < bar[0] <= 900, bar  # the colour bar with its ticks, visible without scrolling
    page.close()
