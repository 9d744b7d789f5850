"""Structure from motion on real CO3D frames (slow: about a minute)."""

from pathlib import Path

import numpy as np
import pytest

from uns_pose.data.co3d import read_video
from uns_pose.eval.sfm import relative_rotation_errors
from uns_pose.geometry.cameras import ndc_to_opencv
from uns_pose.reconstruct.sfm import SfmConfig, run_sfm, write_sfm_video

pytestmark = pytest.mark.slow


def _gt_cameras(folder: Path) -> tuple[list[str], np.ndarray]:
    data = np.load(folder / "gt_cameras.npz")
    names = sorted(p.name for p in folder.glob("*.jpg"))
    # Only rotations are compared, so the NDC intrinsics do not matter here.
    cams = np.stack([ndc_to_opencv(R, T, f, np.zeros(2), 100, 100)[0] for R, T, f in zip(data["gtR"], data["gtT"], data["gtFL"])])
    return names, cams


def test_sfm_on_real_apple_frames(shared_data, tmp_path):
    folder = shared_data / "real" / "co3d_apple_110_13051_23361"
    names, gt = _gt_cameras(folder)
    result = run_sfm(folder, SfmConfig())
    assert len(result.image_names) >= 16, f"registered {len(result.image_names)} of 20"
    index = [names.index(n) for n in result.image_names]
    errors = relative_rotation_errors(result.camera_from_world, gt[index])
    assert np.median(errors) <= 2.0, f"median relative rotation error {np.median(errors):.2f} deg"
    assert len(result.points) > 500
    # Written as a CO3D-layout sequence that the reader takes back unchanged.
    write_sfm_video(result, folder, tmp_path, "apple", "110_13051_23361")
    video = read_video(tmp_path, "apple", "110_13051_23361")
    assert len(video) == len(result.image_names)
    np.testing.assert_allclose(video.camera_from_world, result.camera_from_world, atol=1e-9)
    masks = [video.mask(i) for i in range(len(video))]
    assert 0.02 < np.mean([m.mean() for m in masks]) < 0.9  # hull masks: the object, not the frame
    assert video.meta.get("annotation_format") == "v2"
