"""Geometric peers for the alignment benchmark, on the same (normalised) meshes.

* :func:`principal_axes_icp`: principal axes with the 4 proper sign flips, each polished by
  similarity ICP; the flip with the lowest symmetric Chamfer distance wins.
* :func:`open3d_fpfh_ransac_icp`: Open3D's FPFH features + RANSAC feature matching + point-to-point
  ICP (rigid, on diameter-normalised meshes so scale is handled; needs the ``bench`` extra).
"""

from __future__ import annotations

import numpy as np
import torch

from uns_pose.align.distances import normaliser
from uns_pose.align.ransac import principal_axes_seeds


def _normalised(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    N = normaliser(vertices)
    return vertices @ N[:3, :3].T + N[:3, 3], N


def principal_axes_icp(source: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(4, 4) world reference_from_source for vertex sets (Vs, 3), (Vr, 3)."""
    xs, Ns = _normalised(source)
    xr, Nr = _normalised(reference)
    s_t, r_t = torch.tensor(xs, dtype=torch.float32), torch.tensor(xr, dtype=torch.float32)
    R, t, s = principal_axes_seeds(s_t, r_t, icp_steps=30)
    moved = s[:, None, None] * torch.einsum("hij,pj->hpi", R, s_t) + t[:, None]
    d = torch.cdist(moved, r_t.expand(len(R), -1, -1))
    chamfer = d.min(2).values.mean(1) + d.min(1).values.mean(1)
    k = int(chamfer.argmin())
    T = np.eye(4)
    T[:3, :3] = float(s[k]) * R[k].double().numpy()
    T[:3, 3] = t[k].double().numpy()
    return np.linalg.inv(Nr) @ T @ Ns


def open3d_fpfh_ransac_icp(source: np.ndarray, reference: np.ndarray, seed: int = 0) -> np.ndarray:
    """(4, 4) world reference_from_source by Open3D FPFH + RANSAC + ICP (raises ImportError without open3d)."""
    import open3d as o3d

    xs, Ns = _normalised(source)
    xr, Nr = _normalised(reference)
    voxel = 0.03
    clouds, feats = [], []
    for x in (xs, xr):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x))
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=voxel * 4, max_nn=30))
        feats.append(
            o3d.pipelines.registration.compute_fpfh_feature(pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=voxel * 10, max_nn=100))
        )
        clouds.append(pcd)
    o3d.utility.random.seed(seed)
    reg = o3d.pipelines.registration
    ransac = reg.registration_ransac_based_on_feature_matching(
        clouds[0],
        clouds[1],
        feats[0],
        feats[1],
        True,
        voxel * 3,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(voxel * 3)],
        reg.RANSACConvergenceCriteria(100000, 0.999),
    )
    icp = reg.registration_icp(clouds[0], clouds[1], voxel * 2, ransac.transformation, reg.TransformationEstimationPointToPoint(False))
    return np.linalg.inv(Nr) @ np.asarray(icp.transformation) @ Ns
