import json
import math
from dataclasses import replace

import numpy as np
import pytest

from uns_pose.align.stage import AlignStageConfig, format_alignment_table, run_align, write_overrides
from uns_pose.align.summary import alignment_from_summary
from uns_pose.cli import main as cli_main
from uns_pose.data.labels import read_zsp_labels
from uns_pose.errors import UnsPoseError
from uns_pose.eval.alignment import evaluate_category_alignment


def test_align_stage_on_the_tiny_sample(tiny_sample, tmp_path, capsys):
    config = AlignStageConfig(category="car", data=tiny_sample, out=tmp_path, features=_offline())
    result = run_align(config, progress=False)
    names = set(result.alignment.reference_from_source)
    assert names == {"car_000", "car_001"}
    align_dir = tmp_path / "car" / "alignment"
    for name in names:
        data = json.loads((align_dir / f"{name}.json").read_text())
        T = np.asarray(data["reference_from_source"])
        np.testing.assert_allclose(np.asarray(data["trans"]) @ T, np.eye(4), atol=1e-8)
        assert data["reference_seq"] == result.alignment.reference and data["failure_score"] >= 0
        assert data["symmetry_order"] == 1 and data["failure_score_symmetric"] <= data["failure_score"] + 1e-9  # one path: no evidence
        assert (align_dir / f"{name}.ply").is_file()
        assert (tmp_path / "car" / name / "neural_mesh.npz").stat().st_size < 10e6
    # The driver reads the features from the per-video caches as the pairs need them, never all at once.
    assert set(result.meshes) == names and result.meshes.reads <= len(names) and result.meshes.capacity < 100
    again = run_align(config, progress=False)
    assert again.cached
    summary = alignment_from_summary(json.loads((align_dir / "summary.json").read_text()))
    assert summary.reference == result.alignment.reference and summary.symmetry.order == 1
    assert summary.repairs == {} and math.isinf(summary.repair_threshold)  # two videos: no outlier can be told
    # Anchors: the stage picks them from the filter's viewpoint coverage; a new key, one pair here.
    anchored = run_align(replace(config, pairs="anchors", anchors=1), progress=False)
    assert not anchored.cached and len(anchored.alignment.pairwise) == 2
    assert "pairs: 1 aligned" in format_alignment_table(anchored)
    with pytest.raises(UnsPoseError, match="pairs 'some'"):
        run_align(replace(config, pairs="some"), progress=False)
    with pytest.raises(UnsPoseError, match="anchor_rounds 3"):
        run_align(replace(config, pairs="anchors", anchor_rounds=3), progress=False)
    # A forced reference and a video marked failed come from overrides.json.
    other = next(n for n in names if n != result.alignment.reference)
    write_overrides(config.layout, other, [])
    forced = run_align(config, progress=False)
    assert forced.alignment.reference == other and not forced.cached
    write_overrides(config.layout, None, [other])
    with pytest.raises(UnsPoseError, match="at least 2 are needed"):
        run_align(config, progress=False)


def test_evaluate_cli(tiny_sample, tmp_path, capsys):
    assert cli_main(["align", "--category", "car", "--data", str(tiny_sample), "--out", str(tmp_path), "--features", "offline"]) == 0
    assert cli_main(["evaluate", "--category", "car", "--data", str(tiny_sample), "--out", str(tmp_path), "--references", "2"]) == 0
    out = capsys.readouterr().out
    assert "| car |" in out and "(auto)" in out and "Acc30" in out
    assert cli_main(["evaluate", "--category", "chair", "--data", str(tiny_sample), "--out", str(tmp_path)]) == 2


@pytest.mark.slow
def test_automatic_reference_is_at_least_the_random_mean_on_sample_car(sample_root, tmp_path):
    result = run_align(AlignStageConfig(category="car", data=sample_root, out=tmp_path, features=_offline()), progress=False)
    labels = read_zsp_labels(sample_root / "labels")["car"]
    ev = evaluate_category_alignment("car", result.alignment.reference, result.alignment.pairwise, labels, n_random=5,
                                     consensus=result.alignment.consensus)
    assert ev.automatic.acc30 >= ev.random_mean_std("acc30")[0]
    # Measured with the offline descriptors: 11 of 11 within 30 degrees (Acc30 100), on both numpy SIMD
    # paths; the guard leaves room for a feature change that costs one or two videos.
    assert ev.automatic.acc30 >= 75, ev.errors
    # The failure score ranks the wrong alignments (> 30 degrees) first, before every right one.
    wrong = {s for s, e in ev.errors.items() if e > 30}
    ranked = sorted(ev.errors, key=lambda s: -result.alignment.failure_score[s])
    assert set(ranked[: len(wrong)]) == wrong, {s: (round(ev.errors[s]), round(result.alignment.failure_score[s])) for s in ranked}


def _offline():
    from uns_pose.features.backbone import FeatureConfig

    return FeatureConfig(features="offline")


@pytest.mark.slow
def test_the_sample_mug_is_found_ambiguous_about_up_and_its_correct_videos_are_not_flagged(sample_root, tmp_path):
    result = run_align(AlignStageConfig(category="mug", data=sample_root, out=tmp_path, features=_offline()), progress=False)
    a = result.alignment
    labels = read_zsp_labels(sample_root / "labels")["mug"]
    ev = evaluate_category_alignment("mug", a.reference, a.pairwise, labels, n_random=0, consensus=a.consensus, symmetry=a.symmetry)
    # Measured with the offline descriptors: every video within 30 degrees, yet the plain failure score
    # puts some near 90 (paths turned about the mug's axis); the estimate calls it ambiguous about up
    # at any angle, and modulo that every score is small.
    assert a.symmetry_order == math.inf, a.symmetry
    assert ev.automatic.acc30 == 100 and ev.symmetric.acc30 == 100, ev.errors
    assert max(a.failure_score.values()) > 45
    assert max(a.failure_score_symmetric.values()) < 30, a.failure_score_symmetric
    record = json.loads((tmp_path / "mug" / "alignment" / f"{a.reference}.json").read_text())
    assert record["symmetry_order"] == "inf"  # strict JSON: infinity is written as "inf"


def test_a_tied_choice_is_said_in_the_table_and_kept_by_the_summary(tiny_sample, tmp_path):
    from uns_pose.align.graph import describe_tie
    from uns_pose.align.summary import summary_payload
    from uns_pose.io import to_jsonable

    result = run_align(AlignStageConfig(category="car", data=tiny_sample, out=tmp_path, features=_offline()), progress=False)
    # Two videos: no third gives a path, both score 0 as references, a tie that goes to the first name.
    assert result.alignment.reference == "car_000" and result.alignment.ties == {"reference": ["car_000", "car_001"]}
    assert f"tie: {describe_tie('reference', ['car_000', 'car_001'])}" in format_alignment_table(result)
    payload = json.loads(json.dumps(to_jsonable(summary_payload(result.alignment, "key", "offline", {}))))
    assert alignment_from_summary(payload).ties == {"reference": ["car_000", "car_001"]}
    untied = replace(result, alignment=replace(result.alignment, ties={}))
    assert "tie:" not in format_alignment_table(untied)
