"""Structure from motion for raw captures (pycolmap), written as a CO3D-layout video.

Defaults were chosen on real CO3D frames (``../shared/data/real``): one shared camera (a video has
one lens), guided matching and lower registration thresholds register frames that pycolmap's
defaults leave out, without hurting the rotation accuracy (docs/cli.md, the `sfm` command).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from uns_pose.data.co3d import write_annotations
from uns_pose.data.images import read_mask, read_rgb, write_jpeg, write_png, write_point_cloud
from uns_pose.data.types import Frame, Video, evenly_spaced
from uns_pose.errors import UnsPoseError
from uns_pose.geometry.cameras import camera_centers, optical_axes, project_points, ray_convergence_point

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


@dataclass(frozen=True)
class SfmConfig:
    """pycolmap options that matter for short object-centric videos."""

    single_camera: bool = True
    """All frames share one camera (one lens, fixed zoom); ignored when frame sizes differ."""
    max_image_size: int = 1000
    """Longest image side used for feature extraction, pixels (-1: full size)."""
    max_num_features: int = 8192
    """SIFT features per image."""
    affine_features: bool = False
    """SIFT with affine shape estimation and domain-size pooling (slower, more wide-baseline matches)."""
    max_ratio: float = 0.8
    """Lowe's ratio test of the SIFT matcher."""
    guided_matching: bool = True
    """Re-match with the estimated two-view geometry (more inliers on wide baselines)."""
    matcher: Literal["exhaustive", "sequential"] = "exhaustive"
    """``exhaustive`` (all pairs; fine up to a few hundred frames) or ``sequential``."""
    mask_features: bool = False
    """Detect features on the object only (the background usually helps registration)."""
    init_min_num_inliers: int = 50
    """Inliers needed by the initial pair (pycolmap: 100)."""
    abs_pose_min_num_inliers: int = 15
    """Inliers needed to register a frame (pycolmap: 30)."""
    abs_pose_min_inlier_ratio: float = 0.1
    """Inlier ratio needed to register a frame (pycolmap: 0.25)."""
    init_min_tri_angle: float = 8.0
    """Triangulation angle of the initial pair, degrees (pycolmap: 16)."""
    seed: int = 0
    """Seed of pycolmap's RANSAC and mapper."""


@dataclass(kw_only=True, frozen=True)
class SfmResult:
    """Registered frames and sparse points.

    Attributes:
        image_names: registered frame file names, sorted.
        camera_from_world: (R, 4, 4) OpenCV extrinsics of the registered frames.
        K: (R, 3, 3) pixel intrinsics (SIMPLE_RADIAL distortion dropped, kept in ``distortion``).
        image_sizes: (R, 2) (H, W).
        points: (N, 3) world points; colors: (N, 3) uint8.
        unregistered: frame file names that did not register.
        distortion: (R,) the radial coefficient per frame.
    """

    image_names: list[str]
    camera_from_world: np.ndarray
    K: np.ndarray
    image_sizes: np.ndarray
    points: np.ndarray
    colors: np.ndarray
    unregistered: list[str]
    distortion: np.ndarray


def list_frames(frames_dir: Path) -> list[str]:
    frames_dir = Path(frames_dir)
    if not frames_dir.is_dir():
        raise UnsPoseError(f"{frames_dir}: frames folder is missing")
    names = sorted(p.name for p in frames_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if len(names) < 3:
        raise UnsPoseError(f"{frames_dir}: {len(names)} image(s) found, expected at least 3 ({', '.join(IMAGE_SUFFIXES)})")
    return names


def extract_video_frames(video_path: Path, frames_dir: Path, max_frames: int = 100) -> list[str]:
    """Write up to ``max_frames`` evenly spaced frames of a video file as JPEGs."""
    cap = cv2.VideoCapture(str(video_path))
    if not cap.isOpened():
        raise UnsPoseError(f"{video_path}: cannot open video (missing file or unsupported codec)")
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or 0
    wanted = set(evenly_spaced(total, max_frames).tolist()) if total else None
    names, index = [], 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        if wanted is None or index in wanted:
            name = f"frame{len(names) + 1:06d}.jpg"
            write_jpeg(Path(frames_dir) / name, cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), 95)
            names.append(name)
        index += 1
    cap.release()
    if len(names) < 3:
        raise UnsPoseError(f"{video_path}: decoded {len(names)} frame(s), expected at least 3")
    return names


@contextlib.contextmanager
def _quiet_stderr(enabled: bool):
    """pycolmap logs every step on stderr through glog; keep the terminal readable."""
    if not enabled:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with open(os.devnull, "w") as devnull:
        os.dup2(devnull.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def run_sfm(frames_dir: Path, config: SfmConfig = SfmConfig(), *, masks_dir: Path | None = None, work_dir: Path | None = None,
            quiet: bool = True) -> SfmResult:
    """Feature extraction, matching and incremental mapping over the images of ``frames_dir``."""
    import pycolmap

    frames_dir = Path(frames_dir)
    names = list_frames(frames_dir)
    if config.matcher not in ("exhaustive", "sequential"):
        raise UnsPoseError(f"matcher {config.matcher!r}: expected 'exhaustive' or 'sequential'")
    tmp = tempfile.TemporaryDirectory(prefix="uns_pose_sfm_") if work_dir is None else None
    work = Path(tmp.name if tmp else work_dir)
    work.mkdir(parents=True, exist_ok=True)
    database = work / "database.db"
    database.unlink(missing_ok=True)
    try:
        reader, extraction, matching, pipeline = _colmap_options(config)
        if config.mask_features and masks_dir is not None:
            reader.mask_path = str(_colmap_masks(masks_dir, names, work / "colmap_masks"))
        image_dir, single = _common_size_frames(frames_dir, names, work / "cropped", config.single_camera)
        mode = pycolmap.CameraMode.SINGLE if single else pycolmap.CameraMode.AUTO
        with _quiet_stderr(quiet):
            pycolmap.extract_features(database, image_dir, image_names=names, camera_mode=mode,
                                      reader_options=reader, extraction_options=extraction)
            if config.matcher == "sequential":
                pycolmap.match_sequential(database, matching_options=matching)
            else:
                pycolmap.match_exhaustive(database, matching_options=matching)
            models = pycolmap.incremental_mapping(database, image_dir, work / "sparse", options=pipeline)
        if not models:
            raise UnsPoseError(f"{frames_dir}: structure from motion registered no frames (too little overlap or texture?)")
        return _read_reconstruction(max(models.values(), key=lambda r: r.num_reg_images()), names)
    finally:
        if tmp is not None:
            tmp.cleanup()


def _colmap_options(config: SfmConfig):
    """pycolmap's reader, extraction, matching and mapper options from ``config``."""
    import pycolmap

    reader = pycolmap.ImageReaderOptions()
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = config.max_image_size
    extraction.sift.max_num_features = config.max_num_features
    extraction.sift.estimate_affine_shape = config.affine_features
    extraction.sift.domain_size_pooling = config.affine_features
    matching = pycolmap.FeatureMatchingOptions()
    matching.guided_matching = config.guided_matching
    matching.sift.max_ratio = config.max_ratio
    pipeline = pycolmap.IncrementalPipelineOptions()
    pipeline.random_seed = config.seed
    pipeline.min_model_size = 3
    pipeline.mapper.init_min_num_inliers = config.init_min_num_inliers
    pipeline.mapper.abs_pose_min_num_inliers = config.abs_pose_min_num_inliers
    pipeline.mapper.abs_pose_min_inlier_ratio = config.abs_pose_min_inlier_ratio
    pipeline.mapper.init_min_tri_angle = config.init_min_tri_angle
    return reader, extraction, matching, pipeline


def _colmap_masks(masks_dir: Path, names: list[str], folder: Path) -> Path:
    """Masks as COLMAP wants them: ``<image name>.png``, 0 = ignore."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        mask = read_mask(_mask_for(masks_dir, name))
        cv2.imwrite(str(folder / f"{name}.png"), (mask >= 0.5).astype(np.uint8) * 255)
    return folder


def _common_size_frames(frames_dir: Path, names: list[str], folder: Path, single_camera: bool) -> tuple[Path, bool]:
    """The folder SfM reads and whether all frames share one camera.

    A video has one lens, but CO3D frames are often cropped by a pixel or two. When sizes differ by
    <= 2 %, SfM runs on copies cropped at the bottom/right to the common size (the origin, hence
    K, is unchanged); otherwise pycolmap groups frames by size itself."""
    from PIL import Image

    sizes = []
    for name in names:
        with Image.open(frames_dir / name) as im:
            sizes.append(im.size)
    sizes = np.array(sizes)
    common = sizes.min(0)
    single = single_camera and bool(((sizes.max(0) - common) <= 0.02 * common).all())
    if not single or len(np.unique(sizes, axis=0)) == 1:
        return frames_dir, single
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        image = cv2.imread(str(frames_dir / name), cv2.IMREAD_COLOR)
        cv2.imwrite(str(folder / name), image[: common[1], : common[0]], [cv2.IMWRITE_JPEG_QUALITY, 98])
    return folder, single


def _read_reconstruction(model, names: list[str]) -> SfmResult:
    """A pycolmap Reconstruction's registered frames and points in the project's convention."""
    registered = {im.name: im for im in model.images.values() if im.has_pose}
    reg_names = sorted(registered)
    cams, Ks, sizes, dist = [], [], [], []
    for name in reg_names:
        image = registered[name]
        cam = model.cameras[image.camera_id]
        T = np.eye(4)
        T[:3] = image.cam_from_world().matrix()
        cams.append(T)
        Ks.append(cam.calibration_matrix())
        sizes.append((cam.height, cam.width))
        extra = list(cam.extra_params_idxs())
        dist.append(float(cam.params[extra[0]]) if extra else 0.0)
    points = np.array([p.xyz for p in model.points3D.values()], dtype=np.float64).reshape(-1, 3)
    colors = np.array([p.color for p in model.points3D.values()], dtype=np.uint8).reshape(-1, 3)
    return SfmResult(
        image_names=reg_names,
        camera_from_world=np.stack(cams),
        K=np.stack(Ks),
        image_sizes=np.array(sizes),
        points=points,
        colors=colors,
        unregistered=[n for n in names if n not in registered],
        distortion=np.array(dist),
    )


def _mask_for(masks_dir: Path, image_name: str) -> Path:
    stem = Path(image_name).stem
    for candidate in (f"{stem}.png", f"{image_name}.png", f"{stem}.jpg"):
        if (Path(masks_dir) / candidate).is_file():
            return Path(masks_dir) / candidate
    raise UnsPoseError(f"{masks_dir}: no mask for frame {image_name} (expected {stem}.png)")


def hull_masks(result: SfmResult, radius_fraction: float = 0.35) -> list[np.ndarray]:
    """Masks for captures that come without any: the convex hull of the projections of the sparse
    points near the 3D centre the cameras orbit (optical-axis convergence). The radius is the one
    that would fill ``radius_fraction`` of the median image half-width. Coarse, but it keeps the
    filter and the cleaning meaningful."""
    centers = camera_centers(result.camera_from_world)
    center = ray_convergence_point(centers, optical_axes(result.camera_from_world))
    distance = np.median(np.linalg.norm(centers - center, axis=1))
    focal = np.median(result.K[:, 0, 0])
    half_width = np.median(result.image_sizes[:, 1]) / 2
    radius = radius_fraction * half_width / focal * distance * 2
    near = result.points[np.linalg.norm(result.points - center, axis=1) < radius]
    masks = []
    for T, K, (h, w) in zip(result.camera_from_world, result.K, result.image_sizes):
        mask = np.zeros((h, w), np.uint8)
        if len(near) >= 3:
            uv, depth = project_points(near, T, K)
            uv = uv[depth > 0]
            if len(uv) >= 3:
                cv2.fillConvexPoly(mask, cv2.convexHull(uv.astype(np.float32)).astype(np.int32), 255)
        masks.append(mask.astype(np.float32) / 255)
    return masks


def write_sfm_video(result: SfmResult, frames_dir: Path, root: Path, category: str, sequence: str,
                    masks_dir: Path | None = None) -> Video:
    """Write the registered frames, masks, cameras and points as ``root/category/sequence``."""
    seq_dir = Path(root) / category / sequence
    if seq_dir.exists():
        shutil.rmtree(seq_dir)
    generated = hull_masks(result) if masks_dir is None else None
    frames = []
    for i, name in enumerate(result.image_names):
        number = i + 1
        rgb = read_rgb(Path(frames_dir) / name)
        h, w = rgb.shape[:2]
        image_path = seq_dir / "images" / f"frame{number:06d}.jpg"
        write_jpeg(image_path, rgb, 95)
        mask = read_mask(_mask_for(masks_dir, name), expected_size=(h, w)) if masks_dir is not None else generated[i]
        mask_path = seq_dir / "masks" / f"frame{number:06d}.png"
        write_png(mask_path, (np.clip(mask, 0, 1) * 255).round().astype(np.uint8))
        frames.append(Frame(number, image_path, mask_path, result.camera_from_world[i], result.K[i], (h, w)))
    write_point_cloud(seq_dir / "pointcloud.ply", result.points, result.colors)
    video = Video(category, sequence, tuple(frames), seq_dir / "pointcloud.ply", {
        "source": "uns_pose sfm (pycolmap)",
        "n_points": int(len(result.points)),
        "source_frames": {f"frame{i + 1:06d}.jpg": n for i, n in enumerate(result.image_names)},
        "unregistered": result.unregistered,
        "masks": "given" if masks_dir is not None else "sfm_hull",
        "radial_distortion": result.distortion.tolist(),
    })
    write_annotations(Path(root), category, [video], merge=True)
    return video
