"""Shading for the sample generator on top of the shared rasterizer (:mod:`uns_pose.geometry`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from uns_pose.geometry.rasterizer import interpolate, rasterize
from uns_pose.geometry.transforms import to_screen
from uns_pose.synthetic.scene import PATTERNS, Scene


@dataclass
class RenderedView:
    """One rendered view: rgb (H, W, 3) uint8, mask (H, W) bool, depth (H, W) camera z (inf on
    empty pixels), positions (H, W, 3) canonical surface points."""

    rgb: np.ndarray
    mask: np.ndarray
    depth: np.ndarray
    positions: np.ndarray


class SceneRenderer:
    """Holds a scene's tensors so that many views of it render without re-uploading."""

    def __init__(self, scene: Scene, light_dir: np.ndarray, ambient: float, backdrop: np.ndarray):
        self.vertices = torch.tensor(scene.vertices, dtype=torch.float32)
        self.faces = torch.tensor(scene.faces, dtype=torch.long)
        tri = scene.vertices[scene.faces]
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        self.face_normals = torch.tensor(normals, dtype=torch.float32)
        self.face_material = torch.tensor(scene.face_material, dtype=torch.long)
        self.is_object = torch.tensor(scene.is_object, dtype=torch.bool)
        m = scene.materials
        f32 = lambda a: torch.tensor(np.array(a), dtype=torch.float32)  # noqa: E731
        self.color = f32([x.color for x in m])
        self.pattern = torch.tensor([PATTERNS.index(x.pattern) for x in m])
        self.frequency = f32([x.frequency for x in m])
        self.amplitude = f32([x.amplitude for x in m])
        self.direction = f32([x.direction / max(np.linalg.norm(x.direction), 1e-9) for x in m])
        self.center = f32([x.center for x in m])
        self.axis = f32([x.axis / max(np.linalg.norm(x.axis), 1e-9) for x in m])
        self.phase = f32([x.phase for x in m])
        self.light_dir = torch.tensor(light_dir / np.linalg.norm(light_dir), dtype=torch.float32)
        self.ambient = float(ambient)
        self.backdrop = torch.tensor(backdrop, dtype=torch.float32)

    def _texture(self, positions: torch.Tensor, mat: torch.Tensor) -> torch.Tensor:
        """Pattern value in about [-1, 1] per pixel; positions (P, 3), mat (P,) material ids."""
        freq = self.frequency[mat][:, None]
        phase = self.phase[mat]
        p = positions * freq
        stripes = torch.sin((positions * self.direction[mat]).sum(-1) * freq[:, 0] + phase[:, 0])
        checker = torch.sign(torch.sin(p[:, 0] + phase[:, 0]) * torch.sin(p[:, 1] + phase[:, 1]) * torch.sin(p[:, 2] + phase[:, 2]))
        noise = (torch.sin(p[:, 0] * 1.0 + p[:, 1] * 0.7 + phase[:, 0]) + torch.sin(p[:, 1] * 1.3 - p[:, 2] * 0.9 + phase[:, 1])
                 + torch.sin(p[:, 2] * 1.7 + p[:, 0] * 0.5 + phase[:, 2]) + 0.5 * torch.sin(p.sum(-1) * 2.9)) / 3.0
        rel = positions - self.center[mat]
        axis = self.axis[mat]
        radial = (rel - (rel * axis).sum(-1, keepdim=True) * axis).norm(dim=-1)
        rings = torch.where(radial * freq[:, 0] < 2.2, torch.ones_like(radial), -0.3 * torch.ones_like(radial))
        patterns = torch.stack([torch.zeros_like(stripes), stripes, checker, noise, rings], -1)
        return patterns.gather(1, self.pattern[mat][:, None])[:, 0]

    def render(self, camera_from_canonical: np.ndarray, K: np.ndarray, image_size: tuple[int, int], rng: np.random.Generator,
               noise_sigma: float = 0.012) -> RenderedView:
        """Render with a rigid ``camera_from_canonical`` (4, 4) and pixel ``K`` (3, 3)."""
        h, w = image_size
        T = torch.tensor(camera_from_canonical, dtype=torch.float32)
        screen = to_screen(self.vertices @ T[:3, :3].T + T[:3, 3], torch.tensor(K, dtype=torch.float32))
        with torch.no_grad():
            frags = rasterize(screen, self.faces, (h, w))
            hit = frags.mask
            positions = interpolate(frags, self.faces, self.vertices)
            face = frags.face_index[hit]
            mat = self.face_material[face]
            tex = self._texture(positions[hit], mat)
            base = self.color[mat] * (1 + self.amplitude[mat][:, None] * tex[:, None])
            n = self.face_normals[face]
            view = -(positions[hit] - torch.tensor(np.linalg.inv(camera_from_canonical)[:3, 3], dtype=torch.float32))
            n = torch.where(((n * view).sum(-1, keepdim=True) < 0), -n, n)  # light the side we see
            lambert = (n @ self.light_dir).clamp(min=0)
            shade = self.ambient + (1 - self.ambient) * lambert
            rgb = self.backdrop.expand(h, w, 3).clone()
            rgb[hit] = (base * shade[:, None]).clamp(0, 1)
            mask = torch.zeros(h, w, dtype=torch.bool)
            mask[hit] = self.is_object[face]
        out = rgb.numpy() + rng.normal(0, noise_sigma, size=(h, w, 3))
        return RenderedView(
            rgb=(np.clip(out, 0, 1) * 255).round().astype(np.uint8),
            mask=mask.numpy(),
            depth=frags.depth.numpy(),
            positions=positions.numpy(),
        )
