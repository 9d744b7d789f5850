"""The inspector's alignment state logic without a browser (mirrors viewer/state.py)."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from uns_pose.errors import UnsPoseError
from viewer.state import (
    COLOR_MODES,
    TAU_SLIDER_UNIFORM,
    camera_views,
    color_legend,
    current_gt_error,
    initial_view,
    mark_failed,
    rerun,
    select,
    slider_to_tau,
    tau_to_slider,
    use_as_reference,
    vertex_colors,
    weight_colors,
)


def test_state_loads_reruns_and_saves_actions(states, viewer_args):
    state, _ = states
    assert state.order[-1] == state.reference and state.selected == state.order[0]
    first = state.result
    assert first is not None and first.reference_from_source.shape == (4, 4)
    a = rerun(state, alpha=0.0, tau=math.inf)
    b = rerun(state, alpha=1.0, tau=0.01)
    assert a.loss != b.loss and state.tau == 0.01
    again = rerun(state, num_hypotheses=60, seed=3)
    assert len(again.losses) <= 60 + 24
    assert select(state, state.reference) is None
    with pytest.raises(UnsPoseError, match="not among the aligned videos"):
        select(state, "car_999")
    overrides = viewer_args.out / "car" / "alignment" / "overrides.json"
    try:
        use_as_reference(state, state.order[0])
        mark_failed(state, state.order[0])
        mark_failed(state, state.order[0])  # twice: saved once
        assert json.loads(overrides.read_text()) == {"reference": state.order[0], "failed": [state.order[0]]}
    finally:
        overrides.unlink()  # the other tests share the session's caches


def test_the_page_keeps_the_stage_settings_and_encodes_uniform_weights_once(states):
    state, _ = states
    rerun(state, num_hypotheses=70, seed=4)
    solver = state.solvers[(state.selected, state.reference, 70, 4)]
    assert solver.config == replace(state.config.align, num_hypotheses=70, seed=4)  # nothing of the stage's config dropped
    assert slider_to_tau(TAU_SLIDER_UNIFORM) == math.inf and tau_to_slider(math.inf) == TAU_SLIDER_UNIFORM
    assert tau_to_slider(0.01) == pytest.approx(-2.0) and slider_to_tau(-2.0) == pytest.approx(0.01)


def test_ground_truth_is_shown_not_used(states):
    state, _ = states
    source = state.order[0]
    assert set(state.gt_error) == {source}  # labelled sources only, never the reference
    assert 0 <= current_gt_error(state) <= 180
    select(state, state.reference)
    assert current_gt_error(state) is None


def test_colour_modes(states):
    state, _ = states
    rerun(state, tau=0.01)
    seen = []
    for mode in COLOR_MODES:
        state.color_mode = mode
        ref, src = vertex_colors(state)
        assert ref.shape == (len(state.meshes[state.reference].vertices), 3) and src.dtype == np.uint8
        seen.append(src)
    assert not np.array_equal(seen[0], seen[2]) and not np.array_equal(seen[1], seen[2])
    # The video's own colours: what its frames show at each vertex, not a weight or a feature.
    assert np.array_equal(seen[3], state.meshes[state.selected].colors)
    # The geometric weights are a separate quantity, not the appearance weights again.
    assert not np.allclose(state.result.weights_source, state.result.geometric_weights_source)


def test_weight_colors_and_legend():
    c = weight_colors(np.array([1e-4, 1.0, 1e4, np.nan]))
    assert c.shape == (4, 3) and c.dtype == np.uint8
    assert c[0, 2] > c[0, 0] and c[2, 0] > c[2, 2]
    legend = color_legend(10, 50, ticks=False)
    assert legend.shape == (10, 50, 3) and (legend[0, 0] == c[0]).all() and (legend[0, -1] == c[2]).all()
    ticked = color_legend(24, 256)
    assert ticked.shape == (44, 256, 3) and (ticked[:24] == color_legend(24, 256, ticks=False)).all()
    # a dark tick under each power of ten, 1 (the average) in the middle
    assert (ticked[24:29, [0, 42, 85, 128, 170, 212, 254]] < 100).all() and (ticked[24:29, 100] == 255).all()


def test_cameras_in_the_canonical_frame(states):
    state, _ = states
    ref_views = camera_views(state, state.reference, 4)
    assert len(ref_views) == 4 and ref_views[0].thumbnail.shape[1] == 96
    video = state.videos[state.reference]
    np.testing.assert_allclose(ref_views[0].canonical_from_camera, np.linalg.inv(video.frames[0].camera_from_world), atol=1e-6)
    src_views = camera_views(state, state.selected, 3)
    R = src_views[0].canonical_from_camera[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    # A source camera sits where the alignment maps it.
    T = state.result.reference_from_source
    centre = video_centre(state.videos[state.selected].frames[0].camera_from_world)
    np.testing.assert_allclose(src_views[0].canonical_from_camera[:3, 3], T[:3, :3] @ centre + T[:3, 3], atol=1e-6)
    with pytest.raises(UnsPoseError, match="reference and the selected video"):
        camera_views(state, "car_999")
    view = initial_view(state)
    assert abs(np.linalg.norm(view.up) - 1) < 1e-6 and abs(view.right @ view.up) < 1e-6
    # "right" is the first camera's right (its x axis, OpenCV), where the panel says the source copy is.
    assert view.right @ state.videos[state.reference].frames[0].camera_from_world[0, :3] > 0.5


def video_centre(camera_from_world):
    return -camera_from_world[:3, :3].T @ camera_from_world[:3, 3]


def test_exports_read_back(states, tmp_path):
    import rerun.chunk as rc
    import trimesh

    from viewer.export import export_alignment_json, export_meshes, export_recording
    from viewer.pose_state import predict

    state, pose_state = states
    predict(pose_state, pose_state.order[0])
    rrd = export_recording(state, tmp_path / "x.rrd", pose_state)
    summary = rc.RrdReader(rrd).store().summary()
    for entity in ("/alignment/overlay/reference", "/alignment/overlay/source", "/alignment/correspondences", "/alignment/transform",
                   "/pose/overlay"):
        assert entity in summary
    meshes = export_meshes(state, tmp_path / "m", "glb") + export_meshes(state, tmp_path / "m", "ply")
    assert len(meshes) == 4 and all(len(trimesh.load(p, force="mesh").faces) > 0 for p in meshes)
    record = json.loads(export_alignment_json(state, tmp_path / "a.json").read_text())
    np.testing.assert_allclose(np.asarray(record["trans"]) @ np.asarray(record["reference_from_source"]), np.eye(4), atol=1e-8)


def test_the_page_says_when_a_category_is_ambiguous_about_up(states):
    import numpy as np

    from uns_pose.align.symmetry import SymmetryEstimate
    from viewer.alignment_view import video_table

    state, _ = states
    assert state.symmetry is not None and state.symmetry.order == 1  # two videos: no evidence of a symmetry
    assert "modulo symmetry" not in video_table(state) and "not symmetric about up" in video_table(state)
    source = next(s for s in state.order if s != state.reference)
    two_fold = replace(state, symmetry=SymmetryEstimate(2, np.array([0, 0, 1.0]), 0.3, 0.99, {2: 1.0, 4: 1.0}),
                       failure_score_symmetric={source: 1.5})
    table = video_table(two_fold)
    assert "pose ambiguous about up by 2-fold" in table and f"| {source} | {state.failure_score[source]:.1f} | 1.5 |" in table


def test_the_page_says_what_the_repair_did(states):
    import numpy as np

    from uns_pose.align.repair import Repair
    from viewer.alignment_view import video_table
    from viewer.state import repair_note

    state, _ = states
    source = next(s for s in state.order if s != state.reference)
    assert repair_note(state, source) is None and "repair" not in video_table(state)
    half_turn = np.diag([-1.0, -1.0, 1.0, 1.0])

    def with_repair(after=half_turn, loss_after=0.6, candidate="turn 180 about up", **kwargs):
        repair = Repair(sequence=source, before=np.eye(4), after=after, loss_before=0.8, loss_after=loss_after, candidate=candidate,
                        **kwargs)
        return replace(state, repairs={source: repair})

    repaired = with_repair(adopted=True)
    assert "repaired: turn 180 about up" in video_table(repaired)
    note = repair_note(repaired, source)
    assert "0.800 -> 0.600" in note and "180 deg from the transform before repair" in note
    suggested = with_repair()
    assert "flagged; suggests turn 180 about up" in video_table(suggested)
    assert "is 180 deg from this transform, not adopted" in repair_note(suggested, source)
    kept = with_repair(after=np.eye(4), loss_after=0.8, candidate="kept")
    assert "flagged, kept" in video_table(kept) and repair_note(kept, source).startswith("flagged by its failure score; kept")
    turned = with_repair(adopted=True, reason="ambiguous turn")
    assert "turned: turn 180 about up" in video_table(turned)
    assert repair_note(turned, source).startswith("turned: the category is ambiguous about up")
    tie = with_repair(adopted=True, tied=("via v2",))
    assert repair_note(tie, source).endswith("(tied within the tolerance with via v2: the first in candidate order won)")



def test_the_page_names_the_features(states):
    from viewer.state import features_note

    state, _ = states
    assert features_note(state).startswith(f"features: **{state.backbone}**")
    assert "ImageNet-trained CNN" in features_note(replace(state, backbone="imagenet_efficientnet_lite0"))
    assert "hand-crafted" in features_note(replace(state, backbone="offline"))
