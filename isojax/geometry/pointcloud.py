"""Point clouds (vertices, no faces): the geometry a mesh's faces would give, estimated from the points alone.

    graph      the edges of robust-laplacian's local triangulations (Sharp & Crane 2020; of each point's 30 nearest)
               between points among each other's 8 nearest, and their minimum spanning tree: Dijkstra runs on it
    Laplacian  robust-laplacian's point-cloud Laplacian and its lumped mass (the point areas)
    normals    PCA of each point's nearest neighbours, oriented consistently along a minimum spanning tree of the
               graph (Hoppe et al. 1992), then outwards
    curvature  Gaussian curvature from a quadric fitted in each PCA frame, times the point's area (the angle defect's
               counterpart)

`PointCloudGeometry` holds them for one cloud; `isojax.geometry.mesh.Mesh` builds it on first need.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

__all__ = ["N_NEIGHBORS", "N_NORMAL", "N_GRAPH", "PointCloudGeometry", "laplacian_and_mass", "graph_edges",
           "surface_edges",
           "pca_normals",
           "orient_normals", "gaussian_curvature"]

#: Neighbours of the local triangulations (robust-laplacian's default).
N_NEIGHBORS = 30
#: Neighbours of each point's PCA normal and quadric.
N_NORMAL = 12
#: The geodesic graph keeps the local triangulations' edges between points among each other's N_GRAPH nearest.
N_GRAPH = 8
#: ... and only those whose oriented normals agree better than this (facing sheets have opposite normals).
MIN_NORMAL_DOT = -0.5
#: ... and that run along the surface: |n . e| below this at both ends (e the edge's unit direction, n the PCA
#: normal; an edge between two sheets that touch runs across them, along their normals).
MAX_TANGENT_DOT = 0.6


def laplacian_and_mass(V: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """``(L [n, n], mass [n])``: robust-laplacian's positive semi-definite point-cloud Laplacian and lumped areas."""
    import robust_laplacian

    L, M = robust_laplacian.point_cloud_laplacian(np.ascontiguousarray(V, dtype=np.float64), n_neighbors=N_NEIGHBORS)
    return sp.csr_matrix(L), np.asarray(M.diagonal(), dtype=np.float64)


def graph_edges(L: sp.spmatrix, V: np.ndarray, k: int = N_GRAPH) -> np.ndarray:
    """``[ne, 2]`` int64 unique edges ``i < j`` (sorted): the edges of the local triangulations (the Laplacian's
    sparsity pattern) between points that are among each other's ``k`` nearest, and the minimum spanning tree of
    the local triangulations' edges (so the graph is connected wherever they are). The triangulations alone hold
    long edges that shorten paths; kept to the nearest neighbours their Dijkstra distances follow a mesh's edge
    graph more closely (FAUST tr_reg_003: 0.0040 of the diameter from the mesh's, against 0.0108)."""
    n = len(V)
    T = sp.triu(L, k=1).tocoo()
    keep = T.data != 0
    r, c = T.row[keep], T.col[keep]
    w = np.linalg.norm(V[r] - V[c], axis=1) + 1e-300
    G = sp.coo_matrix((w, (r, c)), shape=(n, n)).tocsr()
    mst = csgraph.minimum_spanning_tree(G).tocoo()
    _, idx = cKDTree(V).query(V, k=min(k + 1, n))
    near = sp.coo_matrix((np.ones(idx[:, 1:].size), (np.repeat(np.arange(n), idx.shape[1] - 1), idx[:, 1:].ravel())),
                         shape=(n, n)).tocsr()
    near = near + near.T
    close = np.asarray(near[r, c]).ravel() > 0
    e = np.concatenate([np.stack([r[close], c[close]], axis=1), np.stack([mst.row, mst.col], axis=1)])
    e = np.unique(np.sort(e, axis=1).astype(np.int64), axis=0)
    return e


def surface_edges(V: np.ndarray, N: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The ``edges`` (sorted ``[ne, 2]``) that run along the surface, and the fewest others that keep it connected.

    Two sheets that touch (an arm against the body) face each other, and an edge between them runs across both,
    along their normals: a short cut no surface path takes. Kept: the edges whose oriented normals agree
    (``n_i . n_j > MIN_NORMAL_DOT``) and that are tangent at both ends (``|n . e| < MAX_TANGENT_DOT``); then the
    minimum spanning tree of all ``edges``, the dropped ones weighted 1000 times their length, so that the graph
    stays connected wherever the local triangulations connect it (a dropped edge returns only where nothing else
    joins its two sides)."""
    n = len(V)
    i, j = edges[:, 0], edges[:, 1]
    d = V[j] - V[i]
    length = np.linalg.norm(d, axis=1)
    d /= np.maximum(length, 1e-300)[:, None]
    along = np.maximum(np.abs(np.einsum("ij,ij->i", N[i], d)), np.abs(np.einsum("ij,ij->i", N[j], d)))
    keep = (np.einsum("ij,ij->i", N[i], N[j]) > MIN_NORMAL_DOT) & (along < MAX_TANGENT_DOT)
    w = np.where(keep, length, 1000.0 * length) + 1e-300
    tree = csgraph.minimum_spanning_tree(sp.coo_matrix((w, (i, j)), shape=(n, n)).tocsr()).tocoo()
    e = np.concatenate([edges[keep], np.stack([tree.row, tree.col], axis=1).astype(np.int64)])
    return np.unique(np.sort(e, axis=1), axis=0)


def pca_normals(V: np.ndarray, k: int = N_NORMAL) -> tuple[np.ndarray, np.ndarray]:
    """``(N [n, 3], idx [n, k])``: unit normals (unoriented), the least-variance direction of each point's ``k``
    nearest points, and those points."""
    _, idx = cKDTree(V).query(V, k=min(k, len(V)))
    P = V[idx] - V[idx].mean(axis=1, keepdims=True)
    _, U = np.linalg.eigh(np.einsum("nki,nkj->nij", P, P))
    return np.ascontiguousarray(U[:, :, 0]), idx


def orient_normals(V: np.ndarray, N: np.ndarray, edges: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Normals flipped to one orientation: along a minimum spanning tree of the graph weighted by
    1 - |n_i . n_j| + |n_i . e| + |n_j . e| (e the edge's direction: flat, tangent neighbours first, where the sign
    is safest; an edge across a gap between two sheets runs along their normals and comes last), then the whole
    (each component) so that the area-weighted sum of n . (x - centroid) is positive (outwards on a closed surface).
    On FAUST's 5K vertices 93-95% of the normals then agree with the mesh's (94% on TOSCA's centaur, 97% on the cat),
    against 85-88% without the tangent terms."""
    n = len(V)
    i, j = edges[:, 0], edges[:, 1]
    e = V[j] - V[i]
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
    w = (1.0 - np.abs(np.einsum("ij,ij->i", N[i], N[j])) + np.abs(np.einsum("ij,ij->i", N[i], e))
         + np.abs(np.einsum("ij,ij->i", N[j], e)) + 1e-9)  # stored zeros would be missing edges
    g = sp.coo_matrix((w, (i, j)), shape=(n, n)).tocsr()
    tree = csgraph.minimum_spanning_tree(g)
    tree = tree + tree.T
    N = N.copy()
    n_comp, comp = csgraph.connected_components(tree, directed=False)
    for root in np.unique(comp, return_index=True)[1]:
        order, pred = csgraph.breadth_first_order(tree, int(root), directed=False)
        sign = np.ones(n)
        child = order[1:]
        dots = np.einsum("ij,ij->i", N[child], N[pred[child]])
        flips = (dots < 0).tolist()
        s = sign.tolist()
        for c, p, f in zip(child.tolist(), pred[child].tolist(), flips, strict=True):  # parents before children
            s[c] = -s[p] if f else s[p]
        N[order] *= np.asarray(s)[order, None]
    for k in range(n_comp):
        sel = comp == k
        c = V[sel].mean(axis=0)
        if np.sum(mass[sel] * np.einsum("ij,ij->i", N[sel], V[sel] - c)) < 0:
            N[sel] *= -1.0
    return N


def gaussian_curvature(V: np.ndarray, N: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``[n]`` Gaussian curvature at each point from the quadric z = a x^2 + b xy + c y^2 + d x + e y fitted (least
    squares) to its neighbours ``idx`` in its frame (z along the normal): K = (4ac - b^2) / (1 + d^2 + e^2)^2."""
    t1 = np.cross(N, np.where(np.abs(N[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(N, t1)
    P = V[idx] - V[:, None, :]
    x, y, z = (np.einsum("nki,ni->nk", P, t) for t in (t1, t2, N))
    A = np.stack([x * x, x * y, y * y, x, y], axis=-1)  # [n, k, 5]
    G = np.einsum("nki,nkj->nij", A, A) + 1e-12 * np.eye(5)
    coef = np.linalg.solve(G, np.einsum("nki,nk->ni", A, z)[..., None])[..., 0]
    a, b, c, d, e = coef.T
    return (4.0 * a * c - b * b) / (1.0 + d * d + e * e) ** 2


class PointCloudGeometry:
    """The estimated geometry of one point cloud ``V`` ``[n, 3]`` (each part computed on first use).

    Attributes:
      L: ``[n, n]`` robust-laplacian's point-cloud Laplacian; mass: ``[n]`` point areas (their sum: the area).
      edges: ``[ne, 2]`` the geodesic graph's edges (`graph_edges`).
    """

    def __init__(self, V: np.ndarray):
        self.V = V
        self.L, self.mass = laplacian_and_mass(V)
        edges = graph_edges(self.L, V)
        N, idx = pca_normals(V)
        N = orient_normals(V, N, edges, self.mass)
        self._normals_and_neighbors = N, idx
        self.edges = surface_edges(V, N, edges)

    @property
    def normals(self) -> np.ndarray:
        """``[n, 3]`` consistently oriented unit normals."""
        return self._normals_and_neighbors[0]

    @functools.cached_property
    def angle_defects(self) -> np.ndarray:
        """``[n]`` Gaussian curvature times point area: what a mesh's angle defect estimates."""
        N, idx = self._normals_and_neighbors
        return gaussian_curvature(self.V, N, idx) * self.mass
