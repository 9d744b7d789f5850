"""Render-and-compare pose inference without ground-truth translation, crop or mask.

1. The model runs on the whole image (letterboxed; optionally at several sides, keeping what all of
   them agree on); pixels where the object's vMF mixture beats the clutter's form the foreground,
   whose largest component's bounding box, tightened on a second look at a crop around it, locates
   the object.
2. The model runs on a crop around that box; the template's vertex features, rendered with the
   shared rasterizer for a 144-pose grid (azimuth x elevation about the canonical up x roll,
   rendered once and reused), are compared with the crop's features: score = mean over pixels of
   max(<F, rendered>, <F, background>), background alone where the template is absent.
3. The best grid poses, and the pose PnP solves from the pixel -> vertex correspondences the
   features predict, are refined by Adam on rotation, image-plane position and depth; the best
   of them is refined further.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from uns_pose.choice import FLOAT32_RTOL, argmin_stable, order_stable
from uns_pose.features.backbone import FeatureConfig, FeatureExtractor
from uns_pose.features.imagenet import fused_for_inference
from uns_pose.geometry.crop import box_mask, crop_around_mask, resample
from uns_pose.geometry.transforms import grid_intrinsics, look_at, rotation_angle_deg
from uns_pose.pose.config import PoseInferenceConfig, PoseTrainConfig
from uns_pose.pose.model import NeuralMeshPoseModel
from uns_pose.pose.network import AZIMUTH_BINS, ELEVATION_BINS, split_viewpoint
from uns_pose.pose.presence import PresenceCheck
from uns_pose.pose.refine import refine_pose
from uns_pose.pose.render_compare import grid_scores, render_grid
from uns_pose.pose.template import Template, horizontal_axes, viewpoint_angles


@dataclass(frozen=True)
class PosePrediction:
    """One image's pose.

    Attributes:
        camera_from_object: (4, 4) rigid, canonical frame -> camera (OpenCV).
        K: (3, 3) intrinsics of the input image.
        score: how much to trust the pose, higher is better: ``match_score`` plus
            ``score_viewpoint_weight`` x the viewpoint head's log-probability of the pose's viewpoint
            (:class:`PoseInferenceConfig`); -1: no object found (then the pose is the identity).
        box: (x0, y0, x1, y1) pixels of the object the detector found (or the one given), None if none.
        timings: seconds per step (detect, features, presence, template_matching, refine).
        viewpoint: where the camera stands about the template's up, in degrees — the pose's
            (``azimuth``, ``elevation``) and the viewpoint head's most likely bins (``head_azimuth``,
            ``head_azimuth_p`` its probability, ``head_elevation``); None without a trained head.
            A pose far from the head's choice is one the image's features and the head disagree on.
    """

    camera_from_object: np.ndarray
    K: np.ndarray
    score: float
    box: tuple | None
    timings: dict
    viewpoint: dict | None = None
    match_score: float | None = None
    """The render-and-compare score alone, in [-1, 1] (None when no object was found)."""
    appearance: float | None = None
    """How much the crop about ``box`` looks like the training objects (:mod:`uns_pose.pose.presence`;
    None without a presence check or a box)."""


def grid_rotations(up: np.ndarray, config: PoseInferenceConfig) -> torch.Tensor:
    """(N, 3, 3) camera_from_canonical rotations of the pose grid (camera looking at the origin)."""
    up = up / np.linalg.norm(up)
    x, y = horizontal_axes(up)
    out = []
    for e in np.deg2rad(config.elevations):
        for a in np.linspace(0, 2 * np.pi, config.azimuths, endpoint=False):
            eye = np.cos(e) * (np.cos(a) * x + np.sin(a) * y) + np.sin(e) * up
            for roll in np.deg2rad(config.in_plane):
                out.append(look_at(eye, np.zeros(3), up=up, roll=roll)[:3, :3])
    return torch.tensor(np.stack(out), dtype=torch.float32)


class PoseEstimator:
    """A trained model + template + backbone, with the pose grid rendered once."""

    def __init__(self, model: NeuralMeshPoseModel, template: Template, *, extractor: FeatureExtractor | None = None,
                 use_stem: bool = False, config: PoseInferenceConfig = PoseInferenceConfig(), image_size: int | None = None,
                 crop_margin: float = FeatureConfig.crop_margin, device: torch.device | str | None = None,
                 temperature: float = PoseTrainConfig.temperature, presence: PresenceCheck | None = None):
        """``extractor``: the frozen backbone (``use_stem``: the model also reads the image), None for a
        learned network (then ``image_size`` is its input side). ``crop_margin`` and ``temperature``:
        those the model was trained with (:class:`uns_pose.pose.checkpoint.PoseCheckpoint`'s).
        ``presence``: fills :attr:`PosePrediction.appearance` (None: left None).
        ``device``: where the model (moved there), the rendered pose grid and the refinement live;
        None: where the model is. Images come in and poses go out on the CPU. With ``config.fused``
        the estimator runs an inference copy of ``model`` as it is now: later changes to ``model``
        (training on) need a new estimator."""
        self.device = next(model.parameters()).device if device is None else torch.device(device)
        self.template, self.extractor, self.use_stem, self.config = template, extractor, use_stem, config
        self.temperature, self.crop_margin, self.presence = temperature, crop_margin, presence
        model.eval().to(self.device)
        self.model = fused_for_inference(model) if config.fused else model
        self.size = image_size if extractor is None else extractor.config.image_size
        self.verts = torch.tensor(template.vertices - template.center, dtype=torch.float32, device=self.device)
        self.faces = torch.tensor(template.faces, dtype=torch.long, device=self.device)
        with torch.no_grad():
            self.vertex_f, self.background_f = model.normalized_memory()
            self.gram = self.vertex_f @ self.vertex_f.T  # (V, V)
        self.grid = model.output_grid(self.size)
        rotations = grid_rotations(template.up, config)
        self.grid_angles = rotation_angle_deg(rotations[:, None].numpy(), rotations[None].numpy())  # (N, N)
        self.rotations = rotations.to(self.device)
        # Nominal crop camera: the template's bounding sphere fills 1 / margin of the crop.
        self.K_nominal = torch.tensor([[self.grid, 0, self.grid / 2], [0, self.grid, self.grid / 2], [0, 0, 1.0]], device=self.device)
        self.depth_nominal = crop_margin * template.diameter
        with torch.no_grad():
            self.rendered = render_grid(self.verts, self.faces, self.vertex_f, self.rotations,
                                        torch.tensor([0, 0, self.depth_nominal], device=self.device), self.K_nominal, self.grid)
        # The grid's cameras look at the centred template from the nominal depth: centre -R^T t.
        offsets = -self.depth_nominal * rotations[:, 2].double().numpy()
        self.grid_viewpoints = torch.tensor(viewpoint_angles(offsets, template.up), dtype=torch.float32, device=self.device)  # (N, 2)

    def viewpoint(self, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """(2,) radians, azimuth about up and elevation (:func:`viewpoint_angles`): where a camera at
        (R (3, 3), t (3,)), centred template -> camera, stands."""
        offset = -(R.T @ t).detach().double().cpu().numpy()
        return torch.tensor(viewpoint_angles(offset[None], self.template.up)[0], dtype=torch.float32, device=self.device)

    def viewpoint_log_prob(self, log_probs: torch.Tensor | None, viewpoints: torch.Tensor) -> torch.Tensor:
        """The viewpoint head's log-probability of azimuth plus that of elevation, each interpolated
        linearly between its bins (azimuth circularly), at ``viewpoints`` (N, 2) radians -> (N,);
        zeros without a head. ``log_probs``: (AZIMUTH_BINS + ELEVATION_BINS,), each part log-softmaxed."""
        if log_probs is None:
            return viewpoints.new_zeros(len(viewpoints))
        azimuth, elevation = split_viewpoint(log_probs[None])
        a = torch.remainder(viewpoints[:, 0], 2 * np.pi) / (2 * np.pi) * AZIMUTH_BINS
        e = ((viewpoints[:, 1] + np.pi / 2) / np.pi * (ELEVATION_BINS - 1)).clamp(0, ELEVATION_BINS - 1)
        return _interpolate(azimuth[0], a, circular=True) + _interpolate(elevation[0], e, circular=False)

    def viewpoint_prior(self, log_probs: torch.Tensor | None, viewpoints: torch.Tensor) -> torch.Tensor:
        """``viewpoint_rank_weight`` x :meth:`viewpoint_log_prob`: what ranking adds to the render-and-compare score."""
        if self.config.viewpoint_rank_weight == 0:
            return viewpoints.new_zeros(len(viewpoints))
        return self.config.viewpoint_rank_weight * self.viewpoint_log_prob(log_probs, viewpoints)

    def features(self, crops: np.ndarray, crop_masks: np.ndarray | None = None) -> torch.Tensor:
        """(B, C, G, G) unit features of (B, S, S, 3) uint8 crops (one forward pass for all)."""
        return self.features_and_viewpoint(crops, crop_masks)[0]

    def features_and_viewpoint(self, crops: np.ndarray, crop_masks: np.ndarray | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """:meth:`features` and the (B, AZIMUTH_BINS + ELEVATION_BINS) log-probabilities of the learned
        network's viewpoint head, azimuth and elevation each normalised (None for the frozen backbone
        + head, and for a learned network trained without the head)."""
        with torch.no_grad():
            pixels = self.use_stem or self.model.learned
            images = torch.from_numpy(crops).to(self.device).permute(0, 3, 1, 2).float() / 255.0 if pixels else None
            if self.model.learned and bool(self.model.viewpoint_trained):
                features, logits = self.model.features_and_viewpoint(images)
                return features, torch.cat([F.log_softmax(part, 1) for part in split_viewpoint(logits)], 1)
            backbone = None if self.model.learned else self.extractor(crops, crop_masks).to(self.device)
            return self.model(backbone, images), None

    def foreground(self, F_map: torch.Tensor) -> torch.Tensor:
        """(G, G) log-odds of object vs clutter under the model's vMF mixture, each class's
        components weighted equally: logmeanexp_v - logmeanexp_b of sim / T.

        The sums the training loss compares (logsumexp) carry a prior of V : Nb for the object, which
        grows with the template, and would let the clutter near an object count as object."""
        T = self.temperature
        fg = torch.logsumexp(torch.einsum("cij,vc->vij", F_map, self.vertex_f) / T, 0) - np.log(len(self.vertex_f))
        bg = torch.logsumexp(torch.einsum("cij,bc->bij", F_map, self.background_f) / T, 0) - np.log(len(self.background_f))
        return fg - bg

    def estimate(
        self, image: np.ndarray, K: np.ndarray, *, box: tuple | None = None, translation: np.ndarray | None = None
    ) -> PosePrediction:
        """Pose of the object in ``image`` (H, W, 3) uint8 with intrinsics ``K`` (3, 3).

        ``box`` (x0, y0, x1, y1) and ``translation`` (camera coordinates of the template centre) are
        only for the paper's protocol (ground-truth crop and translation); leave them None otherwise."""
        return self.estimate_many([image], [K], boxes=[box], translations=[translation])[0]

    def estimate_many(self, images: list[np.ndarray], Ks: list[np.ndarray], *, boxes: list | None = None,
                      translations: list | None = None, batch_size: int = 8) -> list[PosePrediction]:
        """:meth:`estimate` for many images: the network sees ``batch_size`` of them per forward pass
        (both detection passes and the pose crops); matching and refinement run per image. A batched
        step's time is shared evenly among its images in ``timings``."""
        n = len(images)
        boxes, translations = boxes or [None] * n, translations or [None] * n
        out: list[PosePrediction] = []
        for s in range(0, n, batch_size):
            part = slice(s, s + batch_size)
            out += self._estimate_batch(images[part], Ks[part], boxes[part], translations[part])
        return out

    def _estimate_batch(self, images: list, Ks: list, boxes: list, translations: list) -> list[PosePrediction]:
        n = len(images)
        t0 = time.perf_counter()
        boxes = list(boxes)
        todo = [i for i in range(n) if boxes[i] is None]
        for i, box in zip(todo, self.locate_many([images[i] for i in todo], [Ks[i] for i in todo])):
            boxes[i] = box
        detect = (time.perf_counter() - t0) / n
        found = [i for i in range(n) if boxes[i] is not None]
        results = [PosePrediction(np.eye(4), Ks[i], -1.0, None, {"detect": detect}) for i in range(n)]
        if not found:
            return results
        t0 = time.perf_counter()
        crops = [crop_around_mask(images[i], box_mask(boxes[i], *images[i].shape[:2]), Ks[i], self.size, self.crop_margin)
                 for i in found]
        F_maps, log_probs = self.features_and_viewpoint(np.stack([c[0] for c in crops]))
        timings = {"detect": detect, "features": (time.perf_counter() - t0) / len(found)}
        appearance: dict[int, float] = {}
        if self.presence is not None:
            t0 = time.perf_counter()
            similarity = self.presence.similarity([images[i] for i in found], [Ks[i] for i in found], [boxes[i] for i in found])
            appearance = dict(zip(found, map(float, similarity)))
            timings["presence"] = (time.perf_counter() - t0) / len(found)
        for j, i in enumerate(found):
            results[i] = replace(self._solve(F_maps[j], None if log_probs is None else log_probs[j], crops[j][2], Ks[i], boxes[i],
                                             translations[i], dict(timings)), appearance=appearance.get(i))
        return results

    def _solve(self, F_map: torch.Tensor, log_probs: torch.Tensor | None, K_crop: np.ndarray, K: np.ndarray, box: tuple,
               translation: np.ndarray | None, timings: dict) -> PosePrediction:
        """Template matching and refinement on one crop's features (C, G, G) and viewpoint
        log-probabilities (bins,) (or None); K_crop (3, 3) at S px. Candidates are ranked by the
        render-and-compare score plus the viewpoint prior; the reported score weighs the head's
        opinion of the chosen pose by ``score_viewpoint_weight`` instead."""
        t0 = time.perf_counter()
        with torch.no_grad():
            flat = F_map.flatten(1)
            bg = (self.background_f @ flat).amax(0)  # (G G,) the best clutter similarity per cell, for matching and refinement
            similarity = self.vertex_f @ flat  # (V, G G) = <f_v, F>, for matching and every refinement step
            scores = grid_scores(similarity, bg, self.rendered)
            ranked = scores + self.viewpoint_prior(log_probs, self.grid_viewpoints)
        candidates = distinct_best(ranked, self.grid_angles, self.config.refine_candidates)
        timings["template_matching"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        K_grid = torch.tensor(grid_intrinsics(K_crop, self.size, self.grid), dtype=torch.float32, device=self.device)
        match, R, t = self._refine_candidates(similarity.view(-1, self.grid, self.grid), bg.view(self.grid, self.grid), candidates,
                                              K_grid, translation, log_probs)
        timings["refine"] = time.perf_counter() - t0
        pose_viewpoint = self.viewpoint(R, t)
        viewpoint = None if log_probs is None else self.describe_viewpoint(log_probs, pose_viewpoint)
        score = match + self.config.score_viewpoint_weight * float(self.viewpoint_log_prob(log_probs, pose_viewpoint[None])[0])
        R, t = R.double().cpu().numpy(), t.double().cpu().numpy()
        camera_from_object = np.eye(4)
        camera_from_object[:3, :3] = R
        # The template was centred: x_cam = R (x - c) + t.
        camera_from_object[:3, 3] = t - R @ self.template.center
        # -1 is kept for "no object": a found one never reaches it, however much the head disagrees
        return PosePrediction(camera_from_object, K, max(score, -0.999), tuple(float(v) for v in box), timings, viewpoint, match)

    @staticmethod
    def describe_viewpoint(log_probs: torch.Tensor, pose_viewpoint: torch.Tensor) -> dict:
        """The :attr:`PosePrediction.viewpoint` record from the head's (bins,) log-probabilities and
        the pose's (2,) azimuth and elevation in radians."""
        azimuth, elevation = split_viewpoint(log_probs[None])
        a, e = int(azimuth[0].argmax()), int(elevation[0].argmax())
        azimuth_deg, elevation_deg = np.degrees(pose_viewpoint.detach().double().cpu().numpy())
        return {"azimuth": round(float(azimuth_deg), 1), "elevation": round(float(elevation_deg), 1),
                "head_azimuth": (360.0 * a / AZIMUTH_BINS + 180.0) % 360.0 - 180.0,
                "head_azimuth_p": round(float(azimuth[0, a].exp()), 3),
                "head_elevation": -90.0 + 180.0 * e / (ELEVATION_BINS - 1)}

    def locate(self, image: np.ndarray, K: np.ndarray) -> tuple | None:
        """The object's box (x0, y0, x1, y1) in ``image`` (H, W, 3), or None when there is none."""
        return self.locate_many([image], [K])[0]

    def locate_many(self, images: list[np.ndarray], Ks: list[np.ndarray]) -> list[tuple | None]:
        """:meth:`locate` for many images, each pass one forward pass for all (one per scale).

        Pass 1 looks at the whole (letterboxed) image at each of :attr:`detect_sides`; a pixel is
        object where every side's foreground log-odds are positive (where they agree on no region
        large enough, the first side's alone). Pass 2 looks at a crop around what pass 1 found: the
        object is then seen at the scale it was trained at, and the box tightens."""
        if not images:
            return []
        whole = [np.ones(im.shape[:2], np.float32) for im in images]
        maps = [self._foreground_maps(images, Ks, whole, 1.0, side) for side in self.detect_sides]
        boxes = [self._largest_component(maps[0][i]) for i in range(len(images))]
        if len(maps) > 1:  # where the sides agree nowhere (a small or dark object one of them misses), the first decides
            boxes = [self._largest_component(np.minimum.reduce([m[i] for m in maps])) or box for i, box in enumerate(boxes)]
        found = [i for i in range(len(images)) if boxes[i] is not None]
        if found:
            regions = [box_mask(boxes[i], *images[i].shape[:2]) for i in found]
            tight = self._foreground_maps([images[i] for i in found], [Ks[i] for i in found], regions, self.crop_margin * 1.25, self.size)
            for i, full in zip(found, tight):
                boxes[i] = self._largest_component(full)
        return boxes

    @property
    def detect_sides(self) -> list[int]:
        """Input sides (px) of the detector's first pass: ``detect_scales`` x the pose crop's side, each
        but the crop's own rounded to a multiple of 16."""
        return [self.size if k == 1 else max(16, int(round(self.size * k / 16)) * 16) for k in self.config.detect_scales]

    def _refine_candidates(
        self, similarity: torch.Tensor, bg: torch.Tensor, candidates: list[int], K_grid: torch.Tensor, translation: np.ndarray | None,
        log_probs: torch.Tensor | None = None,
    ) -> tuple[float, torch.Tensor, torch.Tensor]:
        """Coarse to fine: a few Adam steps from each candidate grid pose, the rest from the best of
        them. The start position is the crop centre at the nominal depth (rescaled to this crop's
        focal length) unless ``translation`` is given. similarity (V, G, G) = <f_v, F>; bg (G, G)
        the best clutter similarity per cell. Returns (score, R (3, 3), t (3,))."""
        if translation is None:
            depth = self.depth_nominal * float(K_grid[0, 0]) / float(self.K_nominal[0, 0])
            center = torch.linalg.solve(K_grid, torch.tensor([self.grid / 2, self.grid / 2, 1.0], device=self.device)) * depth
        else:
            center = torch.tensor(translation, dtype=torch.float32, device=self.device)
        free = translation is None
        starts = [(self.rotations[k], center) for k in candidates]
        if free and self.config.pnp_start:
            starts += [s for s in [self._pnp_start(similarity, bg, K_grid)] if s is not None]
        short = max(self.config.refine_steps // 4, 1) if len(starts) > 1 else 0
        results = [self._refine(similarity, bg, R, t, K_grid, free, short) for R, t in starts] if short else [(0.0, *starts[0])]
        ranked = [-(r[0] + float(self.viewpoint_prior(log_probs, self.viewpoint(r[1], r[2])[None])[0])) for r in results]
        _, R, t = results[argmin_stable(ranked, FLOAT32_RTOL)]  # a tie: the earlier start (the better grid pose)
        return self._refine(similarity, bg, R, t, K_grid, free, self.config.refine_steps - short)

    def _pnp_start(self, similarity: torch.Tensor, bg: torch.Tensor, K_grid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
        """A start pose (R (3, 3), t (3,)) from the correspondences the features predict: every cell
        where some vertex beats the background, paired with its most similar vertex, solved by
        EPnP inside RANSAC (``pnp_error`` cells). similarity (V, G, G) = <f_v, F>, bg (G, G) the best
        clutter similarity. None with fewer than 6 inliers or the object behind the camera.
        OpenCV's RANSAC draws from its global generator, reseeded here so that an image gets the
        same pose whatever ran before it."""
        G = similarity.shape[-1]
        best, vertex = similarity.flatten(1).max(0)  # (P,) each
        cells = torch.nonzero(best > bg.flatten()).squeeze(1)
        if len(cells) < 6:
            return None
        uv = torch.stack([cells % G, cells // G], 1).double().cpu().numpy() + 0.5  # cell centres
        xyz = self.verts[vertex[cells]].double().cpu().numpy()
        cv2.setRNGSeed(0)
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(xyz, uv, K_grid.double().cpu().numpy(), None, iterationsCount=200,
                                                     reprojectionError=self.config.pnp_error, flags=cv2.SOLVEPNP_EPNP)
        if not ok or inliers is None or len(inliers) < 6 or tvec[2, 0] <= 0:
            return None
        R = torch.tensor(cv2.Rodrigues(rvec)[0], dtype=torch.float32, device=self.device)
        return R, torch.tensor(tvec[:, 0], dtype=torch.float32, device=self.device)

    def _foreground_maps(self, images: list, Ks: list, regions: list, margin: float, side: int) -> list[np.ndarray]:
        """Per image (H, W), the foreground log-odds (:meth:`foreground`) of a ``side`` px crop around
        its ``region`` (H, W) mapped back to image pixels; -1 outside the crop."""
        crops = [crop_around_mask(im, region, K, side, margin) for im, K, region in zip(images, Ks, regions)]
        F_maps = self.features(np.stack([c[0] for c in crops]))
        grid = self.model.output_grid(side)
        out = []
        for image, K, (_, _, K_crop), F_map in zip(images, Ks, crops, F_maps):
            h, w = image.shape[:2]
            margin_map = self.foreground(F_map).cpu().numpy().astype(np.float32)
            A_grid = (grid_intrinsics(K_crop, side, grid) @ np.linalg.inv(K))[:2]  # image px -> grid cells
            to_image = cv2.invertAffineTransform(A_grid)  # diagonal: the intrinsics (fx, fy, cx, cy) have no skew
            out.append(resample(margin_map, (to_image[0, 0], to_image[1, 1]), to_image[:, 2], (w, h), fill=-1.0))
        return out

    def _largest_component(self, log_odds: np.ndarray) -> tuple | None:
        """Box (x0, y0, x1, y1) of the largest connected region where ``log_odds`` (H, W) > 0, None if
        it covers less than ``min_foreground`` of the image."""
        h, w = log_odds.shape
        n, _, stats, _ = cv2.connectedComponentsWithStats((log_odds > 0).astype(np.uint8))
        if n <= 1 or stats[1:, cv2.CC_STAT_AREA].max() < self.config.min_foreground * h * w:
            return None
        x, y, bw, bh = stats[1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])), :4]
        return (float(x), float(y), float(x + bw), float(y + bh))

    def _refine(self, similarity, bg, R0, center, K_grid, free_translation: bool, steps: int):
        """:func:`uns_pose.pose.refine.refine_pose` from a pose (R0, center) -> (score, R, t), on every
        ``refine_stride``-th cell; similarity (V, G, G) = <f_v, F>, bg (G, G) the best clutter similarity per cell."""
        stride = self.config.refine_stride
        cells = slice(stride // 2, None, stride)
        K_small = K_grid if stride == 1 else torch.diag(torch.tensor([1 / stride, 1 / stride, 1.0], device=self.device)) @ K_grid
        return refine_pose(self.verts, self.faces, similarity[:, cells, cells].contiguous(), self.gram, bg[cells, cells].contiguous(), R0,
                           center, K_small, steps=steps, lr=self.config.refine_lr, free_translation=free_translation)


def _interpolate(values: torch.Tensor, position: torch.Tensor, *, circular: bool) -> torch.Tensor:
    """``values`` (n,) read at fractional ``position`` (N,) in [0, n) (circular) or [0, n - 1]."""
    n = len(values)
    low = position.floor().long().clamp(0, n - 1)
    frac = position - low
    high = (low + 1) % n if circular else (low + 1).clamp(max=n - 1)
    return (1 - frac) * values[low] + frac * values[high]


def distinct_best(scores: torch.Tensor, angles_deg: np.ndarray, k: int, min_angle: float = 45.0) -> list[int]:
    """Indices of the ``k`` best-scoring grid poses at least ``min_angle`` degrees apart; scores
    (N,), angles_deg (N, N) between the grid's rotations."""
    picked: list[int] = []
    for i in order_stable(-scores.double().cpu().numpy(), FLOAT32_RTOL):  # scores equal within the tolerance: grid order
        if all(angles_deg[i, j] >= min_angle for j in picked):
            picked.append(i)
        if len(picked) == k:
            break
    return picked
