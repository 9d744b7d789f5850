"""The sample-data generator: CO3D-layout videos with ground truth kept apart, and single
"in-the-wild" test images. Deterministic from a seed.

Ground truth written (read only by evaluation code):
``labels/<category>/<sequence>.json`` — ZSP fields (``trans`` = ``sequence_from_reference``,
``seq``, ``reference_seq``) plus ``world_from_canonical`` (4x4 similarity);
``labels/<category>/wild/<stem>.json`` — ``R``, ``t`` (object -> camera, OpenCV), ``K``, ``image``
(relative to the json), with the visible-object mask beside it.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from uns_pose.data.co3d import write_annotations
from uns_pose.data.images import write_jpeg, write_png, write_point_cloud
from uns_pose.data.types import Frame, Video
from uns_pose.geometry.transforms import image_axes, look_at, rotation_of, similarity_scale
from uns_pose.io import atomic_write_json
from uns_pose.layout import DataLayout
from uns_pose.synthetic.render import SceneRenderer
from uns_pose.synthetic.scene import CATEGORIES, Material, Scene, _box, make_background, make_instance

VIDEO_KINDS = ("good", "far", "offcenter", "narrow")
"""``good`` passes every filter rule; the others are built to fail rule a, b and c respectively."""


@dataclass(frozen=True)
class SampleConfig:
    """What ``make-sample`` generates."""

    out: Path = Path("sample_data")
    """Output root (CO3D layout); replaced category by category."""
    seed: int = 0
    """Seed of every random choice."""
    categories: tuple[str, ...] = ("car", "chair", "mug")
    """Categories to generate (car, chair, mug; also bicycle, a thin object, and bottle and table, symmetric ones, none in the sample)."""
    videos_per_category: int = 12
    """Videos that should pass the filters, per category."""
    failing_videos: bool = True
    """Also make one video built to fail each filter rule (far, offcenter, narrow)."""
    frames_per_video: int = 30
    """Frames per video."""
    wild_per_category: int = 20
    """Single in-the-wild test images per category."""
    image_sizes: tuple[tuple[int, int], ...] = ((224, 224), (192, 256))
    """(H, W) choices for video frames."""
    jpeg_quality: int = 85
    """JPEG quality of frames and test images."""


def random_similarity(rng: np.random.Generator, diameter: float) -> np.ndarray:
    """(4, 4) ``world_from_canonical``: uniform random rotation, scale in [0.5, 2], translation
    up to 3 diameters."""
    S = np.eye(4)
    scale = float(np.exp(rng.uniform(np.log(0.5), np.log(2.0))))
    S[:3, :3] = scale * Rotation.random(random_state=rng).as_matrix()
    S[:3, 3] = rng.uniform(-3, 3, 3) * diameter
    return S


def camera_from_world(camera_from_canonical: np.ndarray, world_from_canonical: np.ndarray) -> np.ndarray:
    """Rigid extrinsics in a similarity-transformed world: camera coordinates are rescaled by the
    world's scale (the projection does not change), so the result stays a rotation + translation."""
    scale = similarity_scale(world_from_canonical)
    R_w = rotation_of(world_from_canonical)
    R_c, t_c = camera_from_canonical[:3, :3], camera_from_canonical[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R_c @ R_w.T
    out[:3, 3] = scale * t_c - R_c @ R_w.T @ world_from_canonical[:3, 3]
    return out


def _instance_scene(category: str, rng: np.random.Generator, *, distractors: int, keep_clear: float):
    parts = make_instance(category, rng)
    verts = np.concatenate([p[0].vertices for p in parts])
    lo, hi = verts.min(0), verts.max(0)
    diameter = float(np.linalg.norm(hi - lo))
    background = make_background(rng, diameter, lo[2], distractors=distractors, keep_clear=keep_clear)
    return parts, background, diameter, lo, hi


def _renderer(parts, rng: np.random.Generator) -> SceneRenderer:
    scene = Scene.from_parts(parts)
    light = np.array([rng.normal(), rng.normal(), rng.uniform(0.8, 2.0)])
    return SceneRenderer(scene, light, ambient=float(rng.uniform(0.35, 0.55)), backdrop=rng.uniform(0.2, 0.8, 3))


def orbit(kind: str, rng: np.random.Generator, diameter: float, n: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Handheld camera path around the canonical origin: (eye, target, roll) per frame."""
    t = np.linspace(0, 1, n, endpoint=False)
    a0 = rng.uniform(0, 2 * np.pi)
    sweep = np.deg2rad(rng.uniform(12, 20)) if kind == "narrow" else 2 * np.pi * rng.uniform(0.92, 1.05)
    sweep *= rng.choice([-1, 1])
    e0 = np.deg2rad(rng.uniform(12, 35))
    amp = np.deg2rad(1.0 if kind == "narrow" else rng.uniform(5, 15))
    elev = e0 + amp * np.sin(2 * np.pi * t * rng.integers(1, 3) + rng.uniform(0, 2 * np.pi))
    dist = (
        diameter
        * {
            "good": rng.uniform(1.5, 2.0),
            "far": rng.uniform(5.5, 6.5),
            "offcenter": rng.uniform(0.95, 1.05),
            "narrow": rng.uniform(1.5, 2.0),
        }[kind]
    )
    dist = dist * (1 + 0.05 * np.sin(2 * np.pi * t * 2 + rng.uniform(0, 6)))
    az = a0 + sweep * t
    path = []
    offsets = rng.normal(size=(n, 3))
    offsets = 0.5 * diameter * offsets / np.linalg.norm(offsets, axis=1, keepdims=True)
    for i in range(n):
        eye = dist[i] * np.array([np.cos(elev[i]) * np.cos(az[i]), np.cos(elev[i]) * np.sin(az[i]), np.sin(elev[i])])
        eye = eye + rng.normal(0, 0.01 * dist[i], 3)
        target = rng.normal(0, 0.02 * diameter, 3)
        if kind == "offcenter":  # close-up that wanders over the object: the optical axes do not meet
            target = target + offsets[i]
        path.append((eye, target, float(rng.normal(0, np.deg2rad(3)))))
    return path


def _sfm_like_points(views, rng: np.random.Generator, diameter: float) -> tuple[np.ndarray, np.ndarray]:
    """Points as SfM would triangulate them: on visible surfaces, denser where the image is textured,
    with noise of 1-2 % of the diameter, holes, >= 20 % background points and a few outliers.
    ``views``: list of RenderedView. Returns canonical (N, 3) points and (N, 3) uint8 colours."""
    n_object = int(np.exp(rng.uniform(np.log(400), np.log(6000))))
    background_share = rng.uniform(0.22, 0.4)
    n_background = int(n_object * background_share / (1 - background_share))
    used = views[:: max(1, len(views) // 12)]
    pts, cols = [], []
    for group, count in ((True, n_object), (False, n_background)):
        per_view = max(1, count // len(used))
        for v in used:
            gray = v.rgb.mean(-1)
            gy, gx = np.gradient(gray)
            weight = np.hypot(gx, gy) + 2.0
            ok = v.mask if group else (~v.mask & np.isfinite(v.depth) & (v.depth < 4 * diameter))
            idx = np.flatnonzero(ok)
            if idx.size == 0:
                continue
            p = weight.ravel()[idx]
            pick = rng.choice(idx, size=min(per_view, idx.size), replace=False, p=p / p.sum())
            pts.append(v.positions.reshape(-1, 3)[pick])
            cols.append(v.rgb.reshape(-1, 3)[pick])
    pts, cols = np.concatenate(pts), np.concatenate(cols)
    pts = pts + rng.normal(0, rng.uniform(0.01, 0.02) * diameter, pts.shape)
    for _ in range(int(rng.integers(1, 3))):  # holes
        c = pts[rng.integers(len(pts))]
        keep = np.linalg.norm(pts - c, axis=1) > rng.uniform(0.08, 0.14) * diameter
        pts, cols = pts[keep], cols[keep]
    n_out = int(rng.uniform(0.02, 0.05) * len(pts))
    outliers = rng.uniform(-1.5, 1.5, (n_out, 3)) * diameter
    pts = np.concatenate([pts, outliers])
    cols = np.concatenate([cols, rng.integers(0, 255, (n_out, 3), dtype=np.uint8)])
    order = rng.permutation(len(pts))
    return pts[order], cols[order]


def make_video(
    root: Path, category: str, sequence: str, kind: str, rng: np.random.Generator, config: SampleConfig
) -> tuple[Video, np.ndarray]:
    """Render one video into ``root/category/sequence``; returns the Video and ``world_from_canonical``."""
    parts, background, diameter, _, _ = _instance_scene(category, rng, distractors=int(rng.integers(4, 9)), keep_clear=2.6)
    renderer = _renderer(parts + background, rng)
    h, w = config.image_sizes[int(rng.integers(len(config.image_sizes)))]
    world_from_canonical = random_similarity(rng, diameter)
    fill = rng.uniform(0.75, 0.9)
    path = orbit(kind, rng, diameter, config.frames_per_video)
    base_dist = np.linalg.norm(path[0][0]) if kind != "far" else np.linalg.norm(path[0][0]) / 3.2
    focal = fill * w * base_dist / diameter
    K = np.array([[focal, 0, w / 2 + rng.normal(0, 1.5)], [0, focal, h / 2 + rng.normal(0, 1.5)], [0, 0, 1]])
    seq_dir = root / category / sequence
    frames, views, masses = [], [], {}
    for i, (eye, target, roll) in enumerate(path):
        cam_can = look_at(eye, target, roll=roll)
        view = renderer.render(cam_can, K, (h, w), rng)
        number = i + 1
        img_path = seq_dir / "images" / f"frame{number:06d}.jpg"
        mask_path = seq_dir / "masks" / f"frame{number:06d}.png"
        write_jpeg(img_path, view.rgb, config.jpeg_quality)
        write_png(mask_path, view.mask.astype(np.uint8) * 255)
        masses[number] = float(view.mask.sum())
        frames.append(Frame(number, img_path, mask_path, camera_from_world(cam_can, world_from_canonical), K.copy(), (h, w)))
        views.append(view)
    points, colors = _sfm_like_points(views, rng, diameter)
    points_world = points @ world_from_canonical[:3, :3].T + world_from_canonical[:3, 3]
    write_point_cloud(seq_dir / "pointcloud.ply", points_world, colors)
    video = Video(
        category,
        sequence,
        tuple(frames),
        seq_dir / "pointcloud.ply",
        {"source": "uns_pose synthetic", "mask_mass": masses, "n_points": int(len(points))},
    )
    return video, world_from_canonical


def make_wild_image(
    root: Path, category: str, stem: str, rng: np.random.Generator, config: SampleConfig, min_visible: float = 0.4, attempts: int = 30
) -> dict:
    """One test image: object anywhere in the frame, clutter, often an occluder. Returns its label.

    Draws are repeated (from the same generator, so still deterministic) until at least
    ``min_visible`` of the object's silhouette is visible and it covers >= 1 % of the image."""
    for _ in range(attempts):
        parts, background, diameter, lo, hi = _instance_scene(category, rng, distractors=int(rng.integers(5, 10)), keep_clear=1.3)
        h, w = [(256, 256), (240, 320), (320, 240)][int(rng.integers(3))]
        az, el = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(2, 45))
        dist = diameter * rng.uniform(1.4, 2.6)
        eye = dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        focal = rng.uniform(0.5, 0.75) * w * dist / diameter
        right, down, _ = image_axes(-eye / dist)
        shift = rng.uniform(-0.22, 0.22, 2) * np.array([w, h]) / focal * dist  # move the object off-centre
        target = -shift[0] * right - shift[1] * down
        occluders = []
        if rng.uniform() < 0.6:
            along = rng.uniform(0.35, 0.6)
            spot = eye * (1 - along) + rng.normal(0, 0.25 * diameter, 3)
            size = diameter * rng.uniform(0.15, 0.35)
            top = spot[2] + rng.uniform(-0.1, 0.25) * diameter
            height = max(top - lo[2], 0.1 * diameter)
            occluders.append(
                (
                    _box([size, size, height], [spot[0], spot[1], lo[2] + height / 2]),
                    Material(rng.uniform(0.1, 0.9, 3), "noise", 20 / diameter, 0.3),
                    False,
                )
            )
        cam = look_at(eye, target, roll=float(rng.normal(0, np.deg2rad(8))))
        K = np.array([[focal, 0, w / 2], [0, focal, h / 2], [0, 0, 1]])
        silhouette = _renderer(parts, np.random.default_rng(0)).render(cam, K, (h, w), np.random.default_rng(0)).mask
        view = _renderer(parts + background + occluders, rng).render(cam, K, (h, w), rng)
        if silhouette.mean() >= 0.01 and view.mask.sum() >= min_visible * silhouette.sum():
            break
    image_path = DataLayout(root).wild_images(category) / f"{stem}.jpg"
    write_jpeg(image_path, view.rgb, config.jpeg_quality)
    label_dir = DataLayout(root).wild_labels(category)
    write_png(label_dir / f"{stem}_mask.png", view.mask.astype(np.uint8) * 255)
    return {
        "R": cam[:3, :3].tolist(),
        "t": cam[:3, 3].tolist(),
        "K": K.tolist(),
        "image": os.path.relpath(image_path, label_dir),
        "mask": f"{stem}_mask.png",
        "category": category,
        "visible_fraction": float(view.mask.sum() / max(silhouette.sum(), 1)),
        "image_fraction": float(view.mask.mean()),
    }


def make_sample(config: SampleConfig = SampleConfig()) -> None:
    """Generate the whole sample dataset under ``config.out`` (one category at a time)."""
    root = Path(config.out)
    kinds = ["good"] * config.videos_per_category + (["far", "offcenter", "narrow"] if config.failing_videos else [])
    for c_index, category in enumerate(config.categories):
        for stale in (root / category, DataLayout(root).category_labels(category), DataLayout(root).wild_images(category)):
            shutil.rmtree(stale, ignore_errors=True)
        videos, transforms = [], {}
        names = []
        for v_index, kind in enumerate(kinds):
            names.append(f"{category}_{v_index:03d}" if kind == "good" else f"{category}_{kind}")
        for v_index, (kind, name) in enumerate(tqdm(list(zip(kinds, names)), desc=f"{category} videos", unit="video")):
            rng = np.random.default_rng([config.seed, c_index, v_index, VIDEO_KINDS.index(kind)])
            video, wfc = make_video(root, category, name, kind, rng, config)
            videos.append(video)
            transforms[name] = wfc
        write_annotations(root, category, videos, merge=False)
        reference = names[0]
        for name, wfc in transforms.items():
            atomic_write_json(
                DataLayout(root).category_labels(category) / f"{name}.json",
                {
                    "trans": wfc @ np.linalg.inv(transforms[reference]),
                    "seq": name,
                    "reference_seq": reference,
                    "world_from_canonical": wfc,
                },
            )
        for i in tqdm(range(config.wild_per_category), desc=f"{category} test images", unit="image"):
            rng = np.random.default_rng([config.seed, c_index, 10_000 + i])
            stem = f"{category}_wild_{i:03d}"
            label = make_wild_image(root, category, stem, rng, config)
            atomic_write_json(DataLayout(root).wild_labels(category) / f"{stem}.json", label)


def make_fresh_wild(out: Path, seed: int, categories: Sequence[str], count: int) -> None:
    """``count`` wild test images of each of ``categories`` under ``out`` from seed ``seed`` (with the
    one two-frame video per category that the generator writes with them), for scoring a pose model
    on images the sample does not hold.

    The generator draws a category's images by its place in its category list, so the list is
    always the generator's own order (car, chair, mug as in the sample, then the others) up to the
    last one asked for: a category's images are the same whichever others are asked for beside it
    (the categories in between are drawn too)."""
    order = list(CATEGORIES) + [c for c in categories if c not in CATEGORIES]
    drawn = tuple(order[: 1 + max(order.index(c) for c in categories)])
    make_sample(SampleConfig(out=Path(out), seed=seed, categories=drawn, videos_per_category=1, failing_videos=False,
                             frames_per_video=2, wild_per_category=count))
