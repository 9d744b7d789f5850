"""Alpha shapes from a scipy Delaunay tetrahedralisation, and closed-manifold checks."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, QhullError, cKDTree

from uns_pose.errors import UnsPoseError

# Faces of a tetrahedron (v0..v3), each listed with the opposite vertex last.
_TET_FACES = np.array([[1, 2, 3, 0], [0, 3, 2, 1], [0, 1, 3, 2], [0, 2, 1, 3]])


def particle_size(points: np.ndarray, k: int = 5) -> float:
    """Mean distance of each point (N, 3) to its k-th nearest neighbour."""
    if len(points) <= k:
        raise UnsPoseError(f"{len(points)} points: need more than {k} for the particle size")
    distances, _ = cKDTree(points).query(points, k=k + 1)
    return float(distances[:, k].mean())


def tetrahedralize(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Delaunay tetrahedra (T, 4), their circumradii (T,) and face neighbours (T, 4) (-1: none)."""
    if len(points) < 4:
        raise UnsPoseError(f"{len(points)} points: an alpha shape needs at least 4")
    try:
        tri = Delaunay(points)
    except QhullError as exc:
        raise UnsPoseError(f"cannot tetrahedralise {len(points)} points (degenerate, e.g. coplanar): {str(exc).splitlines()[0]}") from None
    tets = tri.simplices
    p = points[tets]
    A = 2.0 * (p[:, 1:] - p[:, :1])
    rhs = (p[:, 1:] ** 2).sum(-1) - (p[:, :1] ** 2).sum(-1)
    det = np.linalg.det(A)
    radius = np.full(len(tets), np.inf)
    good = np.abs(det) > 1e-12 * np.abs(A).max() ** 3
    centers = np.linalg.solve(A[good], rhs[good][..., None])[..., 0]
    radius[good] = np.linalg.norm(centers - p[good, 0], axis=1)
    return tets, radius, tri.neighbors


def _tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    p = points[tets]
    return np.abs(np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))) / 6.0


def boundary_faces(points: np.ndarray, tets: np.ndarray, keep: np.ndarray, neighbors: np.ndarray) -> np.ndarray:
    """Outward-oriented boundary triangles (M, 3) of the union of the kept tetrahedra: the faces
    whose neighbour across is not kept (or absent)."""
    kept = np.flatnonzero(keep)
    out = []
    for local, (a, b, c, _) in enumerate(_TET_FACES):
        nb = neighbors[kept, _TET_FACES[local, 3]]  # neighbour opposite the face's free vertex
        exposed = (nb < 0) | ~keep[np.maximum(nb, 0)]
        t = tets[kept[exposed]]
        tri = t[:, [a, b, c]]
        opposite = points[t[:, _TET_FACES[local, 3]]]
        v0, v1, v2 = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
        normal = np.cross(v1 - v0, v2 - v0)
        inward = np.einsum("ij,ij->i", normal, opposite - v0) > 0
        tri[inward] = tri[inward][:, [0, 2, 1]]
        out.append(tri)
    return np.concatenate(out) if out else np.zeros((0, 3), dtype=np.int64)


def largest_component(points: np.ndarray, tets: np.ndarray, keep: np.ndarray, neighbors: np.ndarray) -> tuple[np.ndarray, int]:
    """The kept tetrahedra restricted to the face-connected component that touches the most points
    (volume would favour a small solid blob over a large, thin-walled object), and that number."""
    kept = np.flatnonzero(keep)
    if kept.size == 0:
        return keep, 0
    index = np.full(len(tets), -1)
    index[kept] = np.arange(kept.size)
    nb = neighbors[kept]
    rows = np.repeat(np.arange(kept.size), 4)
    cols = index[np.maximum(nb.ravel(), 0)]
    link = (nb.ravel() >= 0) & (cols >= 0)
    graph = coo_matrix((np.ones(link.sum()), (rows[link], cols[link])), shape=(kept.size, kept.size))
    _, labels = connected_components(graph, directed=False)
    corner_labels = np.repeat(labels, 4)
    pairs = np.unique(np.stack([corner_labels, tets[kept].ravel()], 1), axis=0)
    n_points = np.bincount(pairs[:, 0], minlength=labels.max() + 1)
    volume = np.bincount(labels, weights=_tet_volumes(points, tets[kept]))
    best = np.lexsort((volume, n_points))[-1]
    out = np.zeros_like(keep)
    out[kept[labels == best]] = True
    return out, int(n_points[best])


def is_closed_manifold(faces: np.ndarray) -> bool:
    """True if every edge has exactly two faces with opposite orientation and every vertex has a
    single fan of faces (no pinched vertices). ``faces``: (F, 3)."""
    if len(faces) < 4:
        return False
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    # Each directed edge once, and its reverse present: closed, consistently oriented, 2 faces per edge.
    keys = directed[:, 0].astype(np.int64) * (faces.max() + 1) + directed[:, 1]
    rev = directed[:, 1].astype(np.int64) * (faces.max() + 1) + directed[:, 0]
    if len(np.unique(keys)) != len(keys) or not np.isin(rev, keys).all():
        return False
    # Vertex fans: corners (face, vertex) joined across each edge; one component per vertex.
    n_f = len(faces)
    corner = lambda f, k: f * 3 + k  # noqa: E731
    order = np.argsort(keys)
    sorted_keys = keys[order]
    partner = order[np.searchsorted(sorted_keys, rev)]  # index of the reverse directed edge
    edge_face = np.tile(np.arange(n_f), 3)
    edge_local = np.repeat(np.arange(3), n_f)  # edge k goes from local vertex k to (k + 1) % 3
    # Edge (a -> b) of face f, reverse (b -> a) of face g: corner(f, a) ~ corner(g, a's local in g).
    g = edge_face[partner]
    g_local_b = edge_local[partner]  # in g the edge is b -> a, so a is at local (k + 1) % 3
    rows = corner(edge_face, edge_local)
    cols = corner(g, (g_local_b + 1) % 3)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * n_f, 3 * n_f))
    n_comp, _ = connected_components(graph, directed=False)
    return n_comp == len(np.unique(faces))


def alpha_shape(points: np.ndarray, alpha: float, tetrahedra=None) -> tuple[np.ndarray, int]:
    """Boundary faces (M, 3) of the largest face-connected union of Delaunay tetrahedra whose
    circumradius is below ``alpha``, and how many of the points that union touches.
    ``tetrahedra``: the output of :func:`tetrahedralize`, to reuse."""
    tets, radius, neighbors = tetrahedra if tetrahedra is not None else tetrahedralize(points)
    keep, n_points = largest_component(points, tets, radius < alpha, neighbors)
    return boundary_faces(points, tets, keep, neighbors), n_points


def compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices; returns (V', 3) vertices and re-indexed (F, 3) faces."""
    used, inverse = np.unique(faces.ravel(), return_inverse=True)
    return vertices[used], inverse.reshape(faces.shape)
