"""Orientation: does a map keep the surface's handedness? (a left/right mirror flip reverses it).

Local frames at the bases (a normal and geodesic tangent directions toward other bases) give each neighboring triple
of bases a turning sign; a map keeps orientation where the signs of a triple and of its image agree. The pipeline uses
the agreement to choose among sign-pattern candidates (``flips="orientation"``); the evaluation reports it for any map.
"""

from __future__ import annotations

import weakref

import numpy as np

__all__ = [
    "vertex_normals",
    "mesh_normals",
    "Frames",
    "tangent_directions",
    "orientation_signs",
    "neighbor_triples",
    "orientation_agreement",
]


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``[nv, 3]`` area-weighted unit vertex normals, flipped for a closed mesh whose winding points inwards."""
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # 2 x area x unit normal
    N = np.zeros_like(V)
    for c in range(3):
        np.add.at(N, F[:, c], fn)
    volume = np.einsum("ij,ij->", V[F[:, 0]], fn) / 6.0  # signed volume (meaningful for closed meshes)
    N *= -1.0 if volume < 0 else 1.0
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)


_NORMALS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # Mesh -> its vertex normals


def mesh_normals(mesh) -> np.ndarray:
    """`vertex_normals` of a `Mesh` (a point cloud's: its PCA normals, oriented consistently,
    `isojax.geometry.pointcloud`), computed once per mesh (a mesh in many pairs, or matched many times)."""
    try:
        return _NORMALS[mesh]
    except (KeyError, TypeError):
        pass
    N = np.array(mesh.cloud.normals) if mesh.is_point_cloud else vertex_normals(mesh.vertices, mesh.faces)
    N.setflags(write=False)
    try:
        _NORMALS[mesh] = N
    except TypeError:  # not weak-referenceable: no memo
        pass
    return N


class Frames:
    """Local frames of a shape's bases, for orientation checks; directions are computed only for the pairs asked.

    The direction at base a toward base b is where the shortest path from b enters a small geodesic ball around a
    (radius ``ball * r``, and at least a's 1-ring): the ball vertex nearest to b, minus a, projected on a's tangent
    plane. It follows the surface, so it is meaningful however far b is and however the shape is posed.

    Attributes:
      N: ``[n, 3]`` unit surface normals at the bases.
    """

    def __init__(self, geo, base_idx, radius: float, ball: float = 0.3):
        self._V = geo.mesh.vertices
        self._base = np.asarray(base_idx, dtype=np.int64)
        self.N = mesh_normals(geo.mesh)[self._base]
        self._rows = geo.rows(self._base)  # [n, nv], the cached block: no copy
        g = geo.graph
        # Longest edge at each vertex (every vertex has an edge: validated meshes have no unreferenced vertices).
        ring = np.maximum.reduceat(g.data, g.indptr[:-1])[self._base]
        self._thr = np.maximum(ball * radius * geo.diameter, ring * (1.0 + 1e-9))
        n = len(self._base)
        self._entry = np.full((n, n), -1, dtype=np.int64)  # memo: where b's path enters a's ball

    def entry(self, a, b) -> np.ndarray:
        """``[t]`` vertex where the path from base ``b[t]`` enters base ``a[t]``'s ball (computed once per pair)."""
        a, b = np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64)
        todo = self._entry[a, b] < 0
        if todo.any():
            pa, pb = a[todo], b[todo]
            order = np.argsort(pa, kind="stable")
            pa, pb = pa[order], pb[order]
            cuts = np.flatnonzero(np.diff(pa)) + 1
            for ga, gb in zip(np.split(pa, cuts), np.split(pb, cuts), strict=True):
                ua = int(ga[0])
                ball = np.flatnonzero(self._rows[ua] <= self._thr[ua])
                self._entry[ua, gb] = ball[np.argmin(self._rows[np.ix_(gb, ball)], axis=1)]
        return self._entry[a, b]

    def directions(self, a, b) -> np.ndarray:
        """``[t, 3]`` unit tangent directions at bases ``a`` toward bases ``b`` (zero where a == b)."""
        a = np.asarray(a, dtype=np.int64)
        e = self.entry(a, b)
        u = self._V[e] - self._V[self._base[a]]
        u -= np.einsum("tx,tx->t", u, self.N[a])[:, None] * self.N[a]
        u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
        return u * (e != self._base[a])[:, None]

    @property
    def U(self) -> np.ndarray:
        """``[n, n, 3]`` every direction (for small n: inspection and tests)."""
        n = len(self._base)
        a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        return self.directions(a.ravel(), b.ravel()).reshape(n, n, 3)


def tangent_directions(geo, base_idx, radius: float, ball: float = 0.3) -> Frames:
    """The `Frames` of a shape's bases (directions are computed lazily, for the pairs an orientation check needs).

    Args:
      geo: the mesh's `MeshGeodesics` (its cached rows from the bases are used).
      base_idx: ``[n]`` base vertices.
      radius: patch radius r, normalised.
      ball: ball radius as a fraction of r.
    """
    return Frames(geo, base_idx, radius, ball)


def orientation_signs(frames: Frames, a, b, c, min_sin: float = 0.2) -> np.ndarray:
    """Sign of the turn from direction (a -> b) to (a -> c) about a's normal, for index arrays ``a, b, c``; 0 where
    the two directions are too close in angle (|sin| < ``min_sin``) for the sign to be trusted."""
    a = np.asarray(a, dtype=np.int64)
    s = np.einsum("tx,tx->t", np.cross(frames.directions(a, b), frames.directions(a, c)), frames.N[a])
    return np.where(np.abs(s) >= min_sin, np.sign(s), 0.0)


def neighbor_triples(D: np.ndarray, cutoff: float) -> np.ndarray:
    """``[t, 3]`` triples (a, b, c), b != c both base neighbors of a (within ``cutoff``), every ordered pair."""
    A = (np.asarray(D) <= cutoff) & ~np.eye(len(D), dtype=bool)
    rows, cols = np.nonzero(A)  # row-major: each base's neighbors are contiguous
    deg = np.bincount(rows, minlength=len(A))
    start = np.cumsum(deg) - deg
    rep = deg[rows]  # edge (a, b) pairs with each of a's deg[a] neighbors c
    a, b = np.repeat(rows, rep), np.repeat(cols, rep)
    offset = np.arange(rep.sum()) - np.repeat(np.cumsum(rep) - rep, rep)
    c = cols[np.repeat(start[rows], rep) + offset]
    keep = b != c
    return np.stack([a[keep], b[keep], c[keep]], axis=1).astype(np.int64)


def orientation_agreement(frames_src: Frames, frames_tgt: Frames, perm, D_src, cutoff, triples=None,
                          signs_src=None) -> float:
    """Fraction of local orientations the map keeps, over triples (a, b, c) with b, c base neighbors of a.

    A correct map keeps nearly all of them (near 1); a whole-body left/right flip is an orientation-reversing
    isometry and reverses nearly all (near 0). Triples with an unmatched base, or whose sign is untrusted on either
    side, are skipped; NaN if none is left. Needs both meshes consistently wound (normals point outwards on closed
    meshes whatever the winding, see `vertex_normals`). Memory is linear in the number of triples.

    Args:
      frames_src: `Frames` of the source bases; frames_tgt: of the target bases.
      perm: ``[n]`` matched target base per source base, -1 for none.
      D_src: ``[n, n]`` normalised source base distances; cutoff: neighbor radius (2r).
      triples: `neighbor_triples` ``(D_src, cutoff)``, if already computed (several maps of one pair).
      signs_src: ``orientation_signs(frames_src, *triples.T)``, if already computed (with ``triples``: the source's
        side is the same for every map of a pair).
    """
    perm = np.asarray(perm)
    tri = neighbor_triples(D_src, cutoff) if triples is None else triples
    img = perm[tri]
    ok = np.all(img >= 0, axis=1)
    tri, img = tri[ok], img[ok]
    if len(tri) == 0:
        return float("nan")
    s_s = orientation_signs(frames_src, tri[:, 0], tri[:, 1], tri[:, 2]) if signs_src is None or triples is None \
        else np.asarray(signs_src)[ok]
    s_t = orientation_signs(frames_tgt, img[:, 0], img[:, 1], img[:, 2])
    keep = (s_s != 0) & (s_t != 0)
    return float(np.mean(s_s[keep] == s_t[keep])) if keep.any() else float("nan")
