"""Pose refinement: Adam on (rotation vector, image-plane shift, log depth) of one start pose,
ascending the render-and-compare score of :func:`uns_pose.pose.render_compare.refinement_score`.

On the CPU in float32 every step runs without autograd: the fused kernels give the score's
gradient in screen space and the chain to the six parameters is written out (the projection,
the rigid map, the rotation vector's Jacobian). A refinement step is a few hundred pixels of
arithmetic; the ~60 small torch ops, the autograd engine and ``torch.optim.Adam`` around them cost
about twice as much as the kernels themselves. Elsewhere (CUDA) the same loop runs on autograd.
"""

from __future__ import annotations

import math

import numpy as np
import roma
import torch
from scipy.spatial.transform import Rotation

from uns_pose.geometry.rasterizer import visible_faces_array
from uns_pose.pose.render_compare import fused_kernels, refinement_score

_BETAS, _EPS = (0.9, 0.999), 1e-8
"""``torch.optim.Adam``'s defaults, which :class:`Adam` reproduces."""


class Adam:
    """``torch.optim.Adam`` (default betas and eps, no weight decay) on one vector, shaped like
    ``params``: the same operations in the same order, for loops too short to pay for the
    optimiser's machinery."""

    def __init__(self, params: torch.Tensor, lr: float):
        self.lr, self.step_count = lr, 0
        self.exp_avg, self.exp_avg_sq = torch.zeros_like(params), torch.zeros_like(params)

    def step(self, params: torch.Tensor, grad: torch.Tensor) -> None:
        """``params`` (n,) updated in place from the loss gradient ``grad`` (n,)."""
        self.step_count += 1
        beta1, beta2 = _BETAS
        self.exp_avg.lerp_(grad, 1 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        step_size = self.lr / (1 - beta1 ** self.step_count)
        denom = (self.exp_avg_sq.sqrt() / (1 - beta2 ** self.step_count) ** 0.5).add_(_EPS)
        params.addcdiv_(self.exp_avg, denom, value=-step_size)


def skew(v: np.ndarray) -> np.ndarray:
    """(3,) -> (3, 3) the cross-product matrix [v]x."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotvec_gradient(omega: np.ndarray, E: np.ndarray, grad_E: np.ndarray) -> np.ndarray:
    """d loss / d omega (3,) from d loss / d E (3, 3), E = exp([omega]x) (3, 3).

    From the closed form of the exponential map's derivative (Gallego and Yezzi, J. Math. Imaging
    Vis. 2015), dE/domega_i = (omega_i [omega]x + [omega x (I - E) e_i]x) E / |omega|^2: with
    A = grad_E E^T and a its axial vector (<A, [u]x> = u . a), the gradient is
    (omega (omega . a) - (I - E)^T (omega x a)) / |omega|^2, which tends to a at omega = 0."""
    A = grad_E @ E.T
    a = np.array([A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1]])
    theta2 = float(omega @ omega)
    if theta2 < 1e-14:
        return a
    return (omega * float(omega @ a) - (np.eye(3) - E).T @ (skew(omega) @ a)) / theta2


def refine_pose(verts: torch.Tensor, faces: torch.Tensor, similarity: torch.Tensor, gram: torch.Tensor, bg: torch.Tensor,
                R0: torch.Tensor, center: torch.Tensor, K: torch.Tensor, *, steps: int, lr: float,
                free_translation: bool) -> tuple[float, torch.Tensor, torch.Tensor]:
    """``steps`` Adam steps from the pose (R0 (3, 3), center (3,)) -> (score, R (3, 3), t (3,)).

    verts (V, 3) the centred template, faces (F, 3) long, similarity (V, G, G) = <f_v, F>, gram
    (V, V) = <f_v, f_w>, bg (G, G) the best clutter similarity per cell, K (3, 3) at the G x G cells.
    The rotation is exp(omega) R0; x, y move in units of the depth, z as log-depth; without
    ``free_translation`` only the rotation moves. Stops early when the template leaves the crop."""
    grid = similarity.shape[-1]
    similarity, bg = similarity.flatten(1), bg.flatten()  # (V, P), (P,)
    tensors = (verts, similarity, gram, bg, R0, center, K)
    if all(x.device.type == "cpu" and x.dtype == torch.float32 for x in tensors):
        objective = _CpuObjective(verts, faces, similarity, gram, bg, R0, center, K, grid)
    else:
        objective = _AutogradObjective(verts, faces, similarity, gram, bg, R0, center, K, grid)
    params = torch.zeros(6, dtype=verts.dtype, device=verts.device)
    adam = Adam(params, lr)
    for _ in range(steps):
        grad, covered = objective(params)
        if not covered:  # the template left the crop: nothing to follow
            break
        grad = -grad  # Adam descends the loss -score
        if not free_translation:
            grad[3:] = 0  # which Adam turns into no step at all
        adam.step(params, grad)
    return objective.final(params)


def pose_from_params(params: torch.Tensor, R0: torch.Tensor, center: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(6,) (rotation vector, shift, log depth) -> R = exp(omega) R0 (3, 3), t (3,)."""
    R = roma.rotvec_to_rotmat(params[:3]) @ R0
    t = torch.cat([center[:2] + params[3:5] * center[2], center[2:] * params[5:].exp()])
    return R, t


class _AutogradObjective:
    """The score and its gradient in the six parameters by autograd (any device)."""

    def __init__(self, verts, faces, similarity, gram, bg, R0, center, K, grid):
        self.args = (verts, faces, similarity, gram, bg)
        self.R0, self.center, self.K, self.grid = R0, center, K, grid

    def __call__(self, params: torch.Tensor) -> tuple[torch.Tensor, bool]:
        """(6,) parameters -> (d score / d parameters (6,), whether any cell sees the template)."""
        params = params.clone().requires_grad_()
        R, t = pose_from_params(params, self.R0, self.center)
        score, covered = refinement_score(*self.args, R, t, self.K, self.grid)
        if not covered:
            return torch.zeros_like(params), False
        return torch.autograd.grad(score, params)[0], True

    def final(self, params: torch.Tensor) -> tuple[float, torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            R, t = pose_from_params(params, self.R0, self.center)
            return float(refinement_score(*self.args, R, t, self.K, self.grid)[0]), R, t


class _CpuObjective:
    """The score and its gradient in the six parameters from the fused kernels and the chain rule
    written out, in numpy (float32 where the kernels take it, float64 for the 3 x 3 algebra)."""

    def __init__(self, verts, faces, similarity, gram, bg, R0, center, K, grid):
        self.verts, self.verts64 = verts.numpy(), verts.double().numpy()
        self.faces = faces.numpy()
        self.kernel_args = (similarity.contiguous().numpy(), gram.contiguous().numpy(), bg.contiguous().numpy(), grid)
        self.R0, self.center, self.K, self.K64 = R0.double().numpy(), center.double().numpy(), K.numpy(), K.double().numpy()
        self.grid = grid

    def pose(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(E = exp(omega) (3, 3), R (3, 3), t (3,)) in float64 from the (6,) parameters."""
        E = Rotation.from_rotvec(params[:3]).as_matrix()  # roma's batched ops take 20x longer on one vector
        c = self.center
        t = np.concatenate([c[:2] + params[3:5] * c[2], c[2:] * _exp(params[5:])])
        return E, E @ self.R0, t

    def _project(self, R: np.ndarray, t: np.ndarray):
        camera = self.verts @ R.astype(np.float32).T + t.astype(np.float32)  # (V, 3) float32, as the torch path
        z = camera[:, 2:3]
        screen = np.concatenate([(camera @ self.K.T)[:, :2] / np.maximum(z, np.float32(1e-6)), z], 1)
        face_index = visible_faces_array(screen, self.faces, (self.grid, self.grid))
        return camera, screen, face_index

    def __call__(self, params: torch.Tensor) -> tuple[torch.Tensor, bool]:
        """(6,) parameters -> (d score / d parameters (6,), whether any cell sees the template); the
        backward kernel recomputes what it needs, so the score itself is not evaluated."""
        p = params.double().numpy()
        E, R, t = self.pose(p)
        camera, screen, face_index = self._project(R, t)
        if not (face_index >= 0).any():
            return torch.zeros(6), False
        g_screen = fused_kernels()[1](screen, self.faces, face_index, *self.kernel_args, np.float32(1.0)).astype(np.float64)  # (V, 3)
        # u, v = (K camera)_{0,1} / max(z, 1e-6), and the screen's z is the camera's
        cam, K = camera.astype(np.float64), self.K64
        z = cam[:, 2]
        depth = np.maximum(z, 1e-6)
        g_uv = g_screen[:, :2] / depth[:, None]
        g_camera = g_uv @ K[:2]
        g_camera[:, 2] += g_screen[:, 2] - (g_uv * (cam @ K[:2].T)).sum(1) / depth * (z > 1e-6)
        g_R = g_camera.T @ self.verts64
        g_t = g_camera.sum(0)
        c = self.center
        grad = np.concatenate([rotvec_gradient(p[:3], E, g_R @ self.R0.T), g_t[:2] * c[2], g_t[2:] * c[2] * _exp(p[5:])])
        return torch.from_numpy(grad.astype(np.float32)), True

    def final(self, params: torch.Tensor) -> tuple[float, torch.Tensor, torch.Tensor]:
        _, R, t = self.pose(params.double().numpy())
        _, screen, face_index = self._project(R, t)
        score = float(fused_kernels()[0](screen, self.faces, face_index, *self.kernel_args))
        return score, torch.from_numpy(R.astype(np.float32)), torch.from_numpy(t.astype(np.float32))


def _exp(x: np.ndarray) -> np.ndarray:
    """``exp`` of a few float64 values by the C library, the same on every CPU: numpy's AVX-512
    ``exp`` differs from its AVX2 one in the last bit, and the refinement's steps compound it."""
    return np.array([math.exp(v) for v in x])
