"""The project's one triangle rasterizer: a pure-torch z-buffer.

It serves the sample generator (RGB, mask, depth), vertex visibility for feature projection and
the pose stage's differentiable render-and-compare. Faces are binned into small square screen tiles
(every face is only tested against the pixels of the tiles its bounding box touches), the
nearest face per pixel wins a ``scatter_reduce`` on depth without gradient, and the barycentric
coordinates of the winning face are then recomputed *with* gradient, so ``bary`` and ``depth``
are differentiable with respect to the screen-space vertices.

Pixel convention: pixel ``(i, j)`` is sampled at ``(u, v) = (j + 0.5, i + 0.5)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

_EPS = 1e-12


@dataclass(frozen=True)
class Fragments:
    """Per-pixel rasterization result.

    Attributes:
        face_index: (H, W) long, index of the visible face, -1 for background.
        bary: (H, W, 3) perspective-correct barycentric coordinates of the visible face (0 on background).
        depth: (H, W) camera-z depth of the visible surface, ``inf`` on background.
    """

    face_index: torch.Tensor
    bary: torch.Tensor
    depth: torch.Tensor

    @property
    def mask(self) -> torch.Tensor:
        """(H, W) bool, True where a face is visible."""
        return self.face_index >= 0


def _edge(a: torch.Tensor, b: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Signed doubled area of triangle (a, b, p); ``a, b, p``: (..., 2)."""
    return (b[..., 0] - a[..., 0]) * (p[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (p[..., 0] - a[..., 0])


def _barycentrics(tri: torch.Tensor, z: torch.Tensor, pix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Screen-space and perspective-correct barycentrics.

    Args:
        tri: (..., 3, 2) screen-space vertices; z: (..., 3) their depths; pix: (..., 2) sample points.
    Returns:
        screen (..., 3), perspective-correct (..., 3), depth (...).
    """
    area = _edge(tri[..., 0, :], tri[..., 1, :], tri[..., 2, :])
    area = torch.where(area.abs() < _EPS, torch.full_like(area, _EPS), area)
    w0 = _edge(tri[..., 1, :], tri[..., 2, :], pix) / area
    w1 = _edge(tri[..., 2, :], tri[..., 0, :], pix) / area
    w2 = 1.0 - w0 - w1
    screen = torch.stack([w0, w1, w2], dim=-1)
    inv = screen / z
    inv_depth = inv.sum(-1)
    return screen, inv / inv_depth[..., None], 1.0 / inv_depth


def rasterize(
    vertices_screen: torch.Tensor,
    faces: torch.Tensor,
    image_size: tuple[int, int],
    *,
    near: float = 1e-4,
    tile: int = 4,
) -> Fragments:
    """Rasterize a triangle mesh that is already in screen space.

    Args:
        vertices_screen: (V, 3) per vertex ``(u, v, z)``: pixel coordinates and camera depth (> 0).
            Gradients flow into ``Fragments.bary`` and ``Fragments.depth``.
        faces: (F, 3) long vertex indices.
        image_size: (H, W) in pixels.
        near: faces with any vertex at depth <= near are skipped (no clipping).
        tile: side of the square tiles the torch path bins faces into, pixels. Small tiles waste the
            fewest samples outside a face's bounding box: 4 px was the fastest of 4/8/16 px, and faster
            than testing every pixel against every face, from 32 to 256 px images with 238 to 15k
            faces. The compiled CPU path tests each face's own pixel box and ignores it.
    Returns:
        :class:`Fragments` of shape (H, W).
    """
    if vertices_screen.ndim != 2 or vertices_screen.shape[-1] != 3:
        raise ValueError(f"vertices_screen: expected shape (V, 3), got {tuple(vertices_screen.shape)}")
    if faces.ndim != 2 or faces.shape[-1] != 3:
        raise ValueError(f"faces: expected shape (F, 3), got {tuple(faces.shape)}")
    height, width = int(image_size[0]), int(image_size[1])
    faces = faces.to(device=vertices_screen.device, dtype=torch.long)
    best_face = visible_faces(vertices_screen, faces, image_size, near=near, tile=tile)
    bary, depth = _winning_barycentrics(vertices_screen, faces, best_face, width)
    return Fragments(face_index=best_face.view(height, width), bary=bary.view(height, width, 3), depth=depth.view(height, width))


@torch.no_grad()
def visible_faces(vertices_screen: torch.Tensor, faces: torch.Tensor, image_size: tuple[int, int], *, near: float = 1e-4,
                  tile: int = 4) -> torch.Tensor:
    """(H W,) long: the nearest face at each pixel, -1 where none — :func:`rasterize`'s z-buffer
    alone, without the barycentrics (for callers that differentiate through the winners themselves).
    vertices_screen (V, 3) ``(u, v, z)``; faces (F, 3) long. Float32 on the CPU takes the compiled
    cull and z-buffer (:func:`visible_faces_array`), anything else the torch ops."""
    if vertices_screen.device.type == "cpu" and vertices_screen.dtype == torch.float32:
        return torch.from_numpy(visible_faces_array(vertices_screen.detach().contiguous().numpy(), faces.long().contiguous().numpy(),
                                                    image_size, near=near))
    height, width = int(image_size[0]), int(image_size[1])
    tri = vertices_screen.detach()[faces]  # (F, 3, 3)
    return _zbuffer_torch(tri, _cull(tri, height, width, near), height, width, near, tile)


def visible_faces_array(vertices_screen: np.ndarray, faces: np.ndarray, image_size: tuple[int, int], *,
                        near: float = 1e-4) -> np.ndarray:
    """:func:`visible_faces` on numpy arrays — vertices_screen (V, 3) float32, faces (F, 3) int64 ->
    (H W,) int64: :func:`_cull` and :func:`_zbuffer_torch` compiled, the same float32 comparisons
    and so the same winners (the ~15 torch or numpy reductions of the cull over (F, 3, 3) took
    longer than the z-buffer itself at refinement sizes)."""
    height, width = int(image_size[0]), int(image_size[1])
    xy, z, keep = _cull_kernel()(vertices_screen, faces, height, width, near, _EPS)
    return _zbuffer_kernel()(xy, z, keep, height, width, near)


_CULL = None


def _cull_kernel():
    """:func:`_cull` as a numba loop over faces: (xy (F, 3, 2), z (F, 3), kept face ids) from screen
    vertices (V, 3) float32 and faces (F, 3), the same float32 comparisons. Compiled on first use,
    cached on disk."""
    global _CULL
    if _CULL is None:
        from numba import njit

        @njit(cache=True)
        def cull(screen, faces, height, width, near, eps):  # pragma: no cover - compiled
            n = faces.shape[0]
            xy = np.empty((n, 3, 2), np.float32)
            z = np.empty((n, 3), np.float32)
            keep = np.empty(n, np.int64)
            kept = 0
            fnear, feps = np.float32(near), np.float32(eps)
            for f in range(n):
                ok = True
                for k in range(3):
                    v = faces[f, k]
                    xy[f, k, 0], xy[f, k, 1], z[f, k] = screen[v, 0], screen[v, 1], screen[v, 2]
                    ok = ok and z[f, k] > fnear and np.isfinite(xy[f, k, 0]) and np.isfinite(xy[f, k, 1])
                a0, a1, b0, b1, c0, c1 = xy[f, 0, 0], xy[f, 0, 1], xy[f, 1, 0], xy[f, 1, 1], xy[f, 2, 0], xy[f, 2, 1]
                area = (b0 - a0) * (c1 - a1) - (b1 - a1) * (c0 - a0)  # _edge(a, b, c)
                ok = ok and abs(area) > feps
                ok = ok and max(a0, b0, c0) >= 0 and max(a1, b1, c1) >= 0 and min(a0, b0, c0) <= width and min(a1, b1, c1) <= height
                if ok:
                    keep[kept] = f
                    kept += 1
            return xy, z, keep[:kept]

        _CULL = cull
    return _CULL


def _pixel_centres(index: torch.Tensor, width: int, dtype: torch.dtype) -> torch.Tensor:
    """(P, 2) sample points ``(j + 0.5, i + 0.5)`` of flat pixel indices (P,)."""
    return torch.stack([(index % width).to(dtype) + 0.5, (index // width).to(dtype) + 0.5], -1)


def _cull(tri: torch.Tensor, height: int, width: int, near: float) -> torch.Tensor:
    """(K,) ids of the faces (F, 3, 3) worth testing: in front of ``near``, not degenerate, finite,
    their bounding box touching the image."""
    xy, z = tri[..., :2], tri[..., 2]
    area = _edge(xy[:, 0], xy[:, 1], xy[:, 2])
    lo, hi = xy.amin(1), xy.amax(1)
    keep = (
        (z > near).all(1)
        & (area.abs() > _EPS)
        & (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] <= width) & (lo[:, 1] <= height)
        & torch.isfinite(xy).all(2).all(1)
    )
    return torch.nonzero(keep).squeeze(1)


_ZBUFFER = None


def _zbuffer_kernel():
    """:func:`_zbuffer_torch` for float32 on the CPU as a numba loop over faces and the pixels of
    their own bounding boxes, with the same float32 per-pixel operations (the same winner at every
    pixel, checked on 1.6 M pixels of random spheres): about 30x faster than the ~30 small torch ops,
    which is most of a render-and-compare step at pose-refinement sizes. Compiled on first use,
    cached on disk.

    The torch path bins faces into tiles so that its chunks vectorise; a loop gains nothing from
    them, and a face of a pixel or two, which the pose template's are at 32 x 32 cells, tested
    against every pixel of the 1-4 tiles of 4 x 4 px it touches took 4x longer (0.34 against 0.09 ms
    a render of the 1,918-face mug template). The box is the pixels whose centres lie in the face's
    extent plus one column and row past it: a centre further out fails the inside test whatever
    its rounding, so every pixel a tile could give the face is still tested, in the same order."""
    global _ZBUFFER
    if _ZBUFFER is None:
        import numpy as np
        from numba import njit

        @njit(cache=True)
        def zbuffer(xy, z, face_ids, height, width, near):  # pragma: no cover - compiled
            best_face = np.full(height * width, -1, np.int64)
            best_depth = np.full(height * width, np.inf, np.float32)
            half = np.float32(0.5)
            tol, fnear, tiny, one = np.float32(-1e-7), np.float32(near), np.float32(1e-12), np.float32(1.0)
            for f in face_ids:
                a0, a1 = xy[f, 0, 0], xy[f, 0, 1]
                b0, b1 = xy[f, 1, 0], xy[f, 1, 1]
                c0, c1 = xy[f, 2, 0], xy[f, 2, 1]
                za, zb, zc = z[f, 0], z[f, 1], z[f, 2]
                x0 = int(min(max(np.floor(min(a0, b0, c0) - half), 0), width - 1))
                x1 = int(min(max(np.floor(max(a0, b0, c0) - half), 0), width - 1))
                y0 = int(min(max(np.floor(min(a1, b1, c1) - half), 0), height - 1))
                y1 = int(min(max(np.floor(max(a1, b1, c1) - half), 0), height - 1))
                area = (b0 - a0) * (c1 - a1) - (b1 - a1) * (c0 - a0)
                if abs(area) < tiny:
                    area = tiny
                for py in range(y0, min(y1 + 2, height)):
                    p1 = np.float32(py) + half
                    for px in range(x0, min(x1 + 2, width)):
                        p0 = np.float32(px) + half
                        w0 = ((c0 - b0) * (p1 - b1) - (c1 - b1) * (p0 - b0)) / area
                        w1 = ((a0 - c0) * (p1 - c1) - (a1 - c1) * (p0 - c0)) / area
                        w2 = one - w0 - w1
                        if w0 < tol or w1 < tol or w2 < tol:
                            continue
                        inv_depth = w0 / za + w1 / zb + w2 / zc
                        depth = one / inv_depth
                        if not depth > fnear:
                            continue
                        k = py * width + px
                        if depth < best_depth[k]:
                            best_depth[k], best_face[k] = depth, f
                        elif depth == best_depth[k] and f > best_face[k]:
                            best_face[k] = f
            return best_face

        _ZBUFFER = zbuffer
    return _ZBUFFER


def _zbuffer_torch(tri: torch.Tensor, face_ids: torch.Tensor, height: int, width: int, near: float, tile: int) -> torch.Tensor:
    """(H W,) nearest face per pixel (-1: none), in torch ops (any device, any dtype): each face is
    tested only against the pixels of the square tiles its bounding box touches, in chunks; one
    scatter picks the nearest per pixel."""
    device, dtype = tri.device, tri.dtype
    best_face = torch.full((height * width,), -1, device=device, dtype=torch.long)
    if face_ids.numel() == 0:
        return best_face
    xy, z = tri[..., :2], tri[..., 2]
    lo, hi = xy[face_ids].amin(1), xy[face_ids].amax(1)
    tiles_x, tiles_y = (width + tile - 1) // tile, (height + tile - 1) // tile
    # Tile range per face; pixel centres sit at +0.5.
    tx0 = ((lo[:, 0] - 0.5) / tile).floor().clamp(0, tiles_x - 1).long()
    tx1 = ((hi[:, 0] - 0.5) / tile).floor().clamp(0, tiles_x - 1).long()
    ty0 = ((lo[:, 1] - 0.5) / tile).floor().clamp(0, tiles_y - 1).long()
    ty1 = ((hi[:, 1] - 0.5) / tile).floor().clamp(0, tiles_y - 1).long()
    nx, ny = tx1 - tx0 + 1, ty1 - ty0 + 1
    counts = nx * ny
    pair_face = torch.repeat_interleave(face_ids, counts)
    offsets = torch.arange(int(counts.sum()), device=device) - torch.repeat_interleave(torch.cumsum(counts, 0) - counts, counts)
    nx_rep = torch.repeat_interleave(nx, counts)
    pair_tx = torch.repeat_interleave(tx0, counts) + offsets % nx_rep
    pair_ty = torch.repeat_interleave(ty0, counts) + offsets // nx_rep
    local = torch.arange(tile * tile, device=device)
    lx, ly = local % tile, local // tile
    # Chunks bound the memory (pairs x tile^2 samples); only samples inside a face are kept.
    chunk = max(1, 2_000_000 // (tile * tile))
    hits_pix, hits_depth, hits_face = [], [], []
    for start in range(0, pair_face.numel(), chunk):
        f = pair_face[start : start + chunk]
        px = pair_tx[start : start + chunk, None] * tile + lx[None]
        py = pair_ty[start : start + chunk, None] * tile + ly[None]
        valid = (px < width) & (py < height)
        pix = torch.stack([px.to(dtype) + 0.5, py.to(dtype) + 0.5], dim=-1)
        screen, _, depth = _barycentrics(xy[f][:, None], z[f][:, None], pix)
        inside = valid & (screen >= -1e-7).all(-1) & (depth > near)
        hits_pix.append((py * width + px)[inside])
        hits_depth.append(depth[inside])
        hits_face.append(f[:, None].expand_as(px)[inside])
    pix_index, depth, face_of = torch.cat(hits_pix), torch.cat(hits_depth), torch.cat(hits_face)
    best_depth = torch.full((height * width,), float("inf"), device=device, dtype=dtype)
    best_depth.scatter_reduce_(0, pix_index, depth, reduce="amin")
    winners = depth <= best_depth[pix_index]
    # Ties (shared edges) resolve to the largest face id, deterministically.
    best_face.scatter_reduce_(0, pix_index[winners], face_of[winners], reduce="amax")
    return best_face


def _winning_barycentrics(vertices_screen: torch.Tensor, faces: torch.Tensor, best_face: torch.Tensor,
                          width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Perspective-correct barycentrics (P, 3) and depth (P,) of the winning face of every pixel,
    recomputed *with* gradient (zeros and inf where no face wins)."""
    n_pix = best_face.numel()
    device, dtype = vertices_screen.device, vertices_screen.dtype
    bary = torch.zeros(n_pix, 3, device=device, dtype=dtype)
    depth = torch.full((n_pix,), float("inf"), device=device, dtype=dtype)
    hit_index = torch.nonzero(best_face >= 0).squeeze(1)
    if hit_index.numel() > 0:
        tri = vertices_screen[faces[best_face[hit_index]]]  # (P, 3, 3)
        _, b, d = _barycentrics(tri[..., :2], tri[..., 2], _pixel_centres(hit_index, width, dtype))
        bary = bary.index_put((hit_index,), b)
        depth = depth.index_put((hit_index,), d)
    return bary, depth


def interpolate(fragments: Fragments, faces: torch.Tensor, vertex_attributes: torch.Tensor) -> torch.Tensor:
    """Interpolate per-vertex attributes with the fragments' barycentrics.

    Args:
        fragments: result of :func:`rasterize`, (H, W).
        faces: (F, 3) the faces that were rasterized.
        vertex_attributes: (V, C) values per vertex.
    Returns:
        (H, W, C), zero on background.
    """
    face_index = fragments.face_index.clamp(min=0)
    corner = vertex_attributes[faces.long()[face_index]]  # (H, W, 3, C)
    out = (fragments.bary[..., None] * corner).sum(-2)
    return out * fragments.mask[..., None].to(out.dtype)
