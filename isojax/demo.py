"""The built-in example pair: a generated, asymmetric creature in two nearly isometric poses.

It stands in front of the pipeline (``mesh -> base vertices -> ...``): `make_demo_pair` builds one closed triangle
surface from an implicit skeleton model and bends it into a second pose, so the pair shares its faces and the
ground-truth map is the identity. Nothing is read from disk or downloaded.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components

from .errors import ConfigError

__all__ = ["DemoPair", "make_demo_pair", "demo_meshes"]


class DemoPair(NamedTuple):
    """Two poses of one generated surface, with the same vertex order (ground truth ``perm[i] = i``).

    Attributes:
        source_vertices: ``[nv, 3]`` float64 vertex positions in the rest pose.
        target_vertices: ``[nv, 3]`` float64 positions of the same vertices in the second ("walk") pose.
        faces: ``[nf, 3]`` int64 triangles shared by both poses, wound counter-clockwise seen from outside.
        description: one line naming the shape, its vertex count and the two poses.
    """

    source_vertices: np.ndarray
    target_vertices: np.ndarray
    faces: np.ndarray
    description: str


class _Joint(NamedTuple):
    """A soft joint: the limb's axis turns by ``angle_deg`` about ``axis``, spread over ``blend`` arc length.

    The tube narrows to ``radius`` around the joint, as elbows and knees do; the strain of a bent tube is about
    radius * curvature, so thin joints and long blends keep the bend nearly isometric.
    """

    at: float  # arc length from the limb's root to the middle of the bend
    blend: float
    axis: tuple[float, float, float]  # in rest coordinates; its component along the limb is dropped
    angle_deg: float
    radius: float


class _Limb(NamedTuple):
    """A straight tube leaving the torso at ``root`` along ``direction`` and ending in a blob (hand, foot, head)."""

    name: str
    root: tuple[float, float, float]  # where the axis leaves the torso: arc length 0
    direction: tuple[float, float, float]
    length: float
    r_root: float
    r_tip: float
    blob_offset: tuple[float, float, float]  # blob centre relative to the tube's end
    blob_radii: tuple[float, float, float]
    joints: tuple[_Joint, ...]


# The creature, about 3 units tall (y up, +x its left, +z its front). Every part differs from its would-be mirror
# image in length, thickness and placement, so there is no left/right (or other) intrinsic symmetry and the extremities
# are told apart by their geodesic distances alone. Joints are the thinnest parts and about two grid cells in radius at
# the default resolution: thinner would pinch on the grid, thicker would stretch more when bent.
# fmt: off
_TORSO = (  # (centre, radii) of smoothly united ellipsoids: chest, belly, and a hump on the back's right side
    ((0.0, 0.50, 0.0), (0.64, 0.50, 0.50)),
    ((0.06, -0.06, 0.06), (0.58, 0.52, 0.52)),
    ((-0.28, 0.56, -0.40), (0.32, 0.30, 0.26)),
)
# Columns: name, root, direction, length, r_root, r_tip, blob_offset, blob_radii, joints (at, blend, axis, angle, r).
_LIMBS = (
    _Limb("left arm", (0.62, 0.62, 0.08), (0.60, -1.0, 0.25), 1.55, 0.16, 0.13, (0.03, -0.02, 0.03), (0.17, 0.13, 0.16),
          (_Joint(0.50, 0.50, (1.0, 0.0, 0.0), -70.0, 0.09), _Joint(1.12, 0.42, (1.0, 0.0, 0.0), -65.0, 0.09))),
    _Limb("right arm", (-0.62, 0.55, 0.12), (-1.0, -0.9, 0.35), 0.72, 0.15, 0.13, (-0.03, 0.0, 0.0),
          (0.15, 0.15, 0.15), (_Joint(0.38, 0.42, (0.0, 1.0, 0.0), -45.0, 0.09),)),
    _Limb("left leg", (0.30, -0.52, 0.05), (0.15, -1.0, 0.05), 0.80, 0.18, 0.14, (0.0, -0.02, 0.09),
          (0.17, 0.11, 0.24), (_Joint(0.42, 0.44, (1.0, 0.0, 0.0), 50.0, 0.09),)),
    _Limb("right leg", (-0.28, -0.54, 0.0), (-0.30, -1.0, 0.0), 0.56, 0.17, 0.14, (0.0, -0.02, 0.09),
          (0.16, 0.11, 0.22), (_Joint(0.29, 0.38, (1.0, 0.0, 0.0), -40.0, 0.09),)),
    _Limb("tail", (0.08, -0.35, -0.50), (0.15, -0.80, -1.0), 1.10, 0.15, 0.11, (0.0, 0.0, 0.0), (0.12, 0.12, 0.12),
          (_Joint(0.50, 0.50, (1.0, 0.0, 0.0), -65.0, 0.09),)),
    _Limb("head", (0.15, 0.92, 0.12), (0.30, 1.0, 0.55), 0.62, 0.15, 0.13, (0.04, 0.20, 0.06), (0.40, 0.36, 0.44),
          (_Joint(0.22, 0.36, (0.0, 0.0, 1.0), 30.0, 0.09),)),
)
# fmt: on
_K_TORSO = 0.22  # smooth-union radius between the torso ellipsoids
_K_ATTACH = 0.12  # fillet radius where a limb meets the torso
_K_BLOB = 0.07  # fillet radius where a tube meets its blob
_ROOT_DEPTH = 0.20  # how far each tube reaches back inside the torso, so the fillet sees a solid join
_PAD_CELLS = 3  # empty cells around the shape, so no grid edge on the border crosses the surface
_MIN_RESOLUTION = 40  # below this the joints are about one cell in radius and their triangles degrade
_N_RELAX = 4  # tangential relaxation sweeps; each is followed by a projection onto the surface
_TABLE = 2048  # samples along each limb's axis for integrating its bent centreline
_MEMBERSHIP_WIDTH = 0.06  # field difference over which a vertex passes from the torso to a limb


def make_demo_pair(*, resolution: int = 64, seed: int = 0) -> DemoPair:
    """Generates the demo creature in a rest pose and a bent ("walk") pose with the same connectivity.

    The surface is the zero set of a smooth union of ellipsoids and tapered tubes along a skeleton (a torso with a
    hump, a head offset to one side, a long and a short arm, a long and a short leg, and a tail), meshed with surface
    nets on a regular grid, relaxed tangentially and projected back onto the zero set. The second pose bends every
    limb, the tail and the neck at one or two soft joints (30 to 70 degrees) by carrying each tube's cross-sections
    along a bent centreline, which keeps the axis lengths exactly and the surface nearly isometric: at the default
    resolution edge lengths change by a median of 0 and a 95th percentile of about 7%, graph geodesic distances by
    a median under 1%.

    Args:
        resolution: grid cells along the longest side (the height) of the creature's bounding box; the vertex count
            grows about as ``resolution**2`` (about 6,200 vertices at 64, 2,400 at 40, 14,000 at 96). At least 40.
        seed: picks a sub-cell shift of the sampling grid, so different seeds mesh the same creature differently;
            the same seed always gives bit-identical arrays.

    Returns:
        A `DemoPair` whose source and target vertices are ``[nv, 3]`` float64 and faces ``[nf, 3]`` int64.

    Raises:
        ConfigError: if ``resolution`` is below 40, or the mesh it yields fails the closed-manifold checks.
    """
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)) or resolution < _MIN_RESOLUTION:
        raise ConfigError(
            f"make_demo_pair: resolution={resolution!r} is too coarse for the demo creature's thin parts; "
            f"pass an integer resolution >= {_MIN_RESOLUTION} (default 64)"
        )
    V, F = _mesh_creature(int(resolution), np.random.default_rng(seed))
    # The walk pose is a function of the rest-pose positions alone, so it is as deterministic as the meshing.
    V_tgt = _walk_pose(V)
    description = (
        f"generated asymmetric creature (torso with hump, offset head, long and short arm, long and short leg, tail), "
        f"{len(V):,} vertices, poses 'rest' and 'walk'"
    )
    return DemoPair(V, V_tgt, F, description)


def demo_meshes(**kw) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """Returns the demo pair as two trimesh meshes (``process=False``, so vertex order is kept).

    Args:
        **kw: passed to `make_demo_pair` (``resolution``, ``seed``).

    Returns:
        ``(source, target)`` meshes sharing one ``[nf, 3]`` face array.
    """
    pair = make_demo_pair(**kw)
    return (
        trimesh.Trimesh(pair.source_vertices, pair.faces, process=False),
        trimesh.Trimesh(pair.target_vertices, pair.faces, process=False),
    )


# ----------------------------------------------------------------------------------------------------------------------
# The implicit model


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (C1): equals ``min(a, b)`` where ``|a - b| >= k``, and rounds the crease elsewhere."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def _ellipsoid(X: np.ndarray, centre, radii) -> np.ndarray:
    """Approximate signed distance ``[n]`` to an ellipsoid at points ``X`` ``[3, n]`` (exact on its surface)."""
    k0 = np.zeros(X.shape[1])
    k1 = np.zeros(X.shape[1])
    for x, c, r in zip(X, centre, radii, strict=True):
        q = (x - c) / r
        k0 += q * q
        k1 += (q / r) ** 2
    k0 = np.sqrt(k0)
    return k0 * (k0 - 1.0) / np.sqrt(np.maximum(k1, 1e-24))


def _tube_radius(limb: _Limb, s: np.ndarray) -> np.ndarray:
    # Smoothstep taper with zero slope at both ends, so the end caps meet the tube without a crease; each joint's
    # waist is a raised cosine twice as wide as its bend.
    t = np.clip(s / limb.length, 0.0, 1.0)
    r = limb.r_root + (limb.r_tip - limb.r_root) * t * t * (3.0 - 2.0 * t)
    for joint in limb.joints:
        w = np.clip((s - joint.at) / joint.blend, -1.0, 1.0)
        base = _tube_radius_base(limb, joint.at)
        r = r + (joint.radius - base) * 0.5 * (1.0 + np.cos(np.pi * w))
    return r


def _tube_radius_base(limb: _Limb, s: float) -> float:
    t = min(max(s / limb.length, 0.0), 1.0)
    return limb.r_root + (limb.r_tip - limb.r_root) * t * t * (3.0 - 2.0 * t)


def _limb_field(X: np.ndarray, limb: _Limb) -> np.ndarray:
    """Approximate signed distance ``[n]`` to one limb, a tapered tube united with its end blob, at ``X`` ``[3, n]``."""
    root, u = np.asarray(limb.root), _unit(limb.direction)
    rel = X - root[:, None]
    s = np.clip(u @ rel, -_ROOT_DEPTH, limb.length)
    d2 = np.zeros(X.shape[1])
    for d in range(3):
        d2 += (rel[d] - s * u[d]) ** 2
    tube = np.sqrt(d2) - _tube_radius(limb, s)
    end = root + limb.length * u + np.asarray(limb.blob_offset)
    return _smin(tube, _ellipsoid(X, end, limb.blob_radii), _K_BLOB)


def _part_fields(P: np.ndarray) -> np.ndarray:
    """``[1 + n_limbs, n]`` fields of the torso and of each limb at points ``P`` ``[n, 3]``."""
    X = np.ascontiguousarray(P.T)
    torso = _ellipsoid(X, *_TORSO[0])
    for centre, radii in _TORSO[1:]:
        torso = _smin(torso, _ellipsoid(X, centre, radii), _K_TORSO)
    return np.stack([torso] + [_limb_field(X, limb) for limb in _LIMBS])


def _field(P: np.ndarray) -> np.ndarray:
    """``[n]`` smooth implicit function of the creature at ``P`` ``[n, 3]``: negative inside, about a distance."""
    parts = _part_fields(P)
    f = parts[0]
    for g in parts[1:]:
        f = _smin(f, g, _K_ATTACH)
    return f


def _bounding_box() -> tuple[np.ndarray, np.ndarray]:
    """Corners ``[3], [3]`` of a box holding every primitive."""
    lo, hi = [], []
    for centre, radii in _TORSO:
        lo.append(np.subtract(centre, radii))
        hi.append(np.add(centre, radii))
    for limb in _LIMBS:
        u = _unit(limb.direction)
        for s in (-_ROOT_DEPTH, limb.length):
            end = np.asarray(limb.root) + s * u
            r = max(limb.r_root, limb.r_tip)
            lo.append(end - r)
            hi.append(end + r)
        blob = np.asarray(limb.root) + limb.length * u + np.asarray(limb.blob_offset)
        lo.append(blob - np.asarray(limb.blob_radii))
        hi.append(blob + np.asarray(limb.blob_radii))
    return np.min(lo, axis=0), np.max(hi, axis=0)


# ----------------------------------------------------------------------------------------------------------------------
# Meshing: surface nets, relaxation, triangulation


def _mesh_creature(resolution: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Meshes the zero set of `_field`; returns ``V`` ``[nv, 3]`` float64 and ``F`` ``[nf, 3]`` int64."""
    lo, hi = _bounding_box()
    h = (hi - lo).max() / resolution
    # The seeded shift moves the grid by under one cell, which changes the sampling but never the shape.
    origin = lo - (_PAD_CELLS - rng.uniform(0.0, 1.0, 3)) * h
    shape = np.ceil((hi - origin) / h).astype(int) + _PAD_CELLS + 1
    axes = [origin[d] + h * np.arange(shape[d]) for d in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    f = _field(grid).reshape(shape)
    # An exact zero would put a crossing on a grid point; nudging it outward keeps every crossing inside an edge.
    f[f == 0.0] = 1e-12 * h
    _disambiguate(f)
    V, quads = _surface_nets(f, origin, h)
    V = _relax(V, quads, h)
    F = _split_quads(V, quads)
    _check_closed_manifold(V, F, resolution)
    return V, F


def _ambiguous_codes() -> np.ndarray:
    """``[256]`` bool: which inside/outside patterns of a cell's corners surface nets cannot mesh as one disc.

    Corner ``(i, j, k)`` is bit ``i + 2 j + 4 k``. A pattern is ambiguous if a face has alternating signs (its two
    crossing pairs would give the dual edge four quads) or the inside or outside corners fall apart into several
    groups along the cube's edges (the cell would hold several sheets but gets one vertex).
    """
    cube_edges = [(c, c | (1 << d)) for c in range(8) for d in range(3) if not c & (1 << d)]
    faces = []
    for d in range(3):
        a, b = [1 << e for e in range(3) if e != d]
        for side in (0, 1 << d):
            faces.append((side, side | a, side | a | b, side | b))
    table = np.zeros(256, dtype=bool)
    for code in range(256):
        inside = [(code >> c) & 1 for c in range(8)]
        if any(inside[p] == inside[r] != inside[q] == inside[t] for p, q, r, t in faces):
            table[code] = True
            continue
        for value in (0, 1):
            members = [c for c in range(8) if inside[c] == value]
            if not members:
                continue
            seen, stack = {members[0]}, [members[0]]
            while stack:
                c = stack.pop()
                for p, q in cube_edges:
                    for x, y in ((p, q), (q, p)):
                        if x == c and inside[y] == value and y not in seen:
                            seen.add(y)
                            stack.append(y)
            table[code] |= len(seen) != len(members)
    return table


_AMBIGUOUS = _ambiguous_codes()


def _disambiguate(f: np.ndarray, max_sweeps: int = 50) -> None:
    """Flips, in place, the sign of samples that make a cell ambiguous for surface nets.

    Ambiguity comes from a surface grazing a grid plane (a sliver thinner than a cell between two samples), whatever
    the resolution. Each sweep flips, in every ambiguous cell, the corner whose sample is closest to the surface: the
    sampled zero set moves by less than a cell there, and the later projection puts the vertices back on the true
    surface.
    """
    n_cells = tuple(s - 1 for s in f.shape)
    offsets = [((c & 1), (c >> 1) & 1, (c >> 2) & 1) for c in range(8)]
    for _ in range(max_sweeps):
        inside = f < 0.0
        code = np.zeros(n_cells, dtype=np.int64)
        for c, (i, j, k) in enumerate(offsets):
            code |= inside[i : i + n_cells[0], j : j + n_cells[1], k : k + n_cells[2]].astype(np.int64) << c
        cells = np.argwhere(_AMBIGUOUS[code])
        if len(cells) == 0:
            return
        corners = cells[:, None, :] + np.array(offsets)[None, :, :]  # [n, 8, 3]
        values = f[corners[..., 0], corners[..., 1], corners[..., 2]]
        pick = corners[np.arange(len(cells)), np.argmin(np.abs(values), axis=1)]
        pick = np.unique(pick, axis=0)
        f[pick[:, 0], pick[:, 1], pick[:, 2]] *= -1.0
    raise AssertionError("surface nets: ambiguous cells remain after flipping; the resolution is far too low")


def _surface_nets(f: np.ndarray, origin: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Naive surface nets on a sampled field.

    Args:
        f: ``[nx + 1, ny + 1, nz + 1]`` field samples, negative inside, positive on the whole border.
        origin: ``[3]`` position of sample ``(0, 0, 0)``.
        h: grid spacing.

    Returns:
        ``V`` ``[nv, 3]``, one vertex per sign-changing cell at the mean of its edge crossings, and ``quads``
        ``[nq, 4]``, one per sign-changing grid edge, counter-clockwise seen from outside.
    """
    inside = f < 0.0
    n_cells = tuple(s - 1 for s in f.shape)
    acc = np.zeros((*n_cells, 3))
    cnt = np.zeros(n_cells)
    crossings = []
    for axis in range(3):
        lo_sl = [slice(None)] * 3
        hi_sl = [slice(None)] * 3
        lo_sl[axis], hi_sl[axis] = slice(None, -1), slice(1, None)
        f0, f1 = f[tuple(lo_sl)], f[tuple(hi_sl)]
        cross = inside[tuple(lo_sl)] != inside[tuple(hi_sl)]
        crossings.append((cross, inside[tuple(lo_sl)]))
        t = np.where(cross, f0 / np.where(cross, f0 - f1, 1.0), 0.0)
        # Crossing point in cell-index coordinates: the edge's start plus t along the edge's axis.
        idx = np.stack(np.meshgrid(*[np.arange(s) for s in cross.shape], indexing="ij"), axis=-1).astype(np.float64)
        idx[..., axis] += t
        idx *= cross[..., None]
        # Each edge touches the (up to) four cells that share it; cell c owns edges c + (0|1) in the other two axes.
        others = [d for d in range(3) if d != axis]
        for da in (0, 1):
            for db in (0, 1):
                sl = [slice(None)] * 3
                sl[others[0]] = slice(da, da + n_cells[others[0]])
                sl[others[1]] = slice(db, db + n_cells[others[1]])
                acc += idx[tuple(sl)]
                cnt += cross[tuple(sl)]
    cell_ids = -np.ones(n_cells, dtype=np.int64)
    active = cnt > 0
    cell_ids[active] = np.arange(active.sum())
    V = origin + h * (acc[active] / cnt[active][:, None])

    quads = []
    for axis, (cross, starts_inside) in enumerate(crossings):
        i, j, k = np.nonzero(cross)
        e = np.stack([i, j, k], axis=1)
        a, b = [d for d in range(3) if d != axis]
        if axis == 1:  # keep (a, b) right-handed with the edge's axis: (z, x) for y-edges
            a, b = b, a
        corners = []
        for da, db in ((1, 1), (0, 1), (0, 0), (1, 0)):  # (-1,-1), (0,-1), (0,0), (-1,0): counter-clockwise in (a, b)
            c = e.copy()
            c[:, a] -= da
            c[:, b] -= db
            corners.append(cell_ids[c[:, 0], c[:, 1], c[:, 2]])
        q = np.stack(corners, axis=1)
        # The quad's normal points along +axis; outward is that way only if the edge runs from inside to outside.
        flip = ~starts_inside[i, j, k]
        q[flip] = q[flip][:, ::-1]
        quads.append(q)
    quads = np.concatenate(quads)
    if (quads < 0).any():  # only possible if the surface touched the grid's border
        raise AssertionError("surface nets: a crossing edge lies on the grid border; enlarge the padding")
    return V, quads


def _relax(V: np.ndarray, quads: np.ndarray, h: float) -> np.ndarray:
    """Evens out the surface-nets vertices by tangential Laplacian steps, each followed by projection onto the surface.

    Projection also removes the grid's staircase error, which linear crossings on a coarse grid leave behind.
    """
    n = len(V)
    e = np.concatenate([quads[:, [0, 1]], quads[:, [1, 2]], quads[:, [2, 3]], quads[:, [3, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    A = ((A + A.T) > 0).astype(np.float64)
    inv_deg = 1.0 / np.asarray(A.sum(axis=1)).ravel()
    V = _project(V, h, n_steps=2)
    f, g = _field_and_gradient(V, h)
    for _ in range(_N_RELAX):
        step = (A @ V) * inv_deg[:, None] - V
        normal = g / np.linalg.norm(g, axis=1, keepdims=True)
        step -= np.sum(step * normal, axis=1, keepdims=True) * normal
        V = V + 0.5 * step
        # One Newton step per sweep suffices: the tangential step leaves each vertex within a small fraction of a
        # cell of the surface. Its gradient also gives the next sweep's normals.
        f, g = _field_and_gradient(V, h)
        V = V - (f / np.maximum(np.sum(g * g, axis=1), 1e-12))[:, None] * g
    return _project(V, h, n_steps=2)


def _field_and_gradient(P: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """`_field` ``[n]`` and its forward-difference gradient ``[n, 3]`` at ``P`` ``[n, 3]``."""
    eps = 1e-4 * h
    vals = _field(np.concatenate([P, P + [eps, 0.0, 0.0], P + [0.0, eps, 0.0], P + [0.0, 0.0, eps]]))
    vals = vals.reshape(4, -1)
    return vals[0], ((vals[1:] - vals[0]) / eps).T


def _project(P: np.ndarray, h: float, n_steps: int) -> np.ndarray:
    """Moves points ``[n, 3]`` onto the zero set by Newton steps along the field's gradient."""
    for _ in range(n_steps):
        f, g = _field_and_gradient(P, h)
        P = P - (f / np.maximum(np.sum(g * g, axis=1), 1e-12))[:, None] * g
    return P


def _split_quads(V: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Splits each quad ``[a, b, c, d]`` into two triangles along its shorter diagonal, keeping the winding."""
    a, b, c, d = quads.T
    ac = np.sum((V[a] - V[c]) ** 2, axis=1) <= np.sum((V[b] - V[d]) ** 2, axis=1)
    t1 = np.where(ac[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(ac[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    return np.concatenate([t1, t2]).astype(np.int64)


def _check_closed_manifold(V: np.ndarray, F: np.ndarray, resolution: int) -> None:
    """Raises `ConfigError` unless ``(V, F)`` is one closed, oriented 2-manifold with no degenerate triangle."""
    problems = []
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = directed[:, 0] * len(V) + directed[:, 1]
    rev = directed[:, 1] * len(V) + directed[:, 0]
    # Closed and consistently oriented: each directed edge appears once and its reverse appears once.
    if len(np.unique(key)) != len(key) or not np.isin(rev, key).all():
        problems.append("edges not shared by exactly two consistently oriented faces")
    # Vertex-manifold: the faces around every vertex form a single fan. Wedges (face corners) at one vertex are
    # linked when their faces share an edge through that vertex; a pinched vertex leaves several groups of wedges.
    n_f = len(F)
    wedge = np.arange(3 * n_f).reshape(3, n_f).T  # wedge[f, c]: corner c of face f
    lookup = sp.coo_matrix((np.arange(len(key)) + 1, (directed[:, 0], directed[:, 1])), shape=(len(V),) * 2).tocsr()
    # Directed edge (F[f,c], F[f,c+1]) of face f and its twin (F[f,c+1], F[f,c]) of face g: face f's wedge at the
    # edge's end F[f,c+1] touches g's wedge at the same vertex, which is g's edge start.
    twin = np.asarray(lookup[directed[:, 1], directed[:, 0]]).ravel() - 1
    if not problems:
        f_of, c_of = np.arange(len(key)) % n_f, np.arange(len(key)) // n_f
        g_of, cg_of = twin % n_f, twin // n_f
        w1 = wedge[f_of, (c_of + 1) % 3]
        w2 = wedge[g_of, cg_of]
        G = sp.coo_matrix((np.ones(len(w1)), (w1, w2)), shape=(3 * n_f,) * 2)
        n_fans = connected_components(G, directed=False)[0]
        if n_fans != len(V):
            problems.append(f"{n_fans - len(V)} pinched (non-manifold) vertices")
    G = sp.coo_matrix((np.ones(len(key)), (directed[:, 0], directed[:, 1])), shape=(len(V),) * 2)
    n_comp = connected_components(G, directed=False)[0]
    if n_comp != 1:
        problems.append(f"{n_comp} connected components")
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    diag2 = np.sum((V.max(0) - V.min(0)) ** 2)
    if (0.5 * area2 <= 1e-10 * diag2).any():
        problems.append("degenerate triangles")
    if np.bincount(F.ravel(), minlength=len(V)).min() == 0:
        problems.append("unreferenced vertices")
    if problems:
        raise ConfigError(
            f"make_demo_pair: resolution={resolution} gives a mesh with {', '.join(problems)}; "
            "pass a higher resolution (the default 64 is checked by the tests)"
        )


# ----------------------------------------------------------------------------------------------------------------------
# The second pose


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``[n, 3, 3]`` rotations by ``angle`` ``[n]`` radians about the unit ``axis`` ``[3]`` (Rodrigues)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def _limb_rotation(limb: _Limb, s: np.ndarray) -> np.ndarray:
    """``[n, 3, 3]`` orientation of the limb's cross-section at arc lengths ``s`` ``[n]`` (root joint applied last)."""
    u = _unit(limb.direction)
    R = np.broadcast_to(np.eye(3), (len(s), 3, 3))
    for joint in limb.joints:
        w = np.asarray(joint.axis, dtype=np.float64)
        w = _unit(w - (w @ u) * u)  # a bend, never a twist about the limb's own axis
        t = np.clip((s - joint.at) / joint.blend + 0.5, 0.0, 1.0)
        R = R @ _axis_angle(w, np.deg2rad(joint.angle_deg) * t * t * (3.0 - 2.0 * t))
    return R


def _walk_pose(V: np.ndarray) -> np.ndarray:
    """Bends the rest-pose vertices ``V`` ``[nv, 3]`` into the walk pose; returns ``[nv, 3]``.

    Each limb carries its cross-section at arc length ``s`` along the bent centreline ``gamma(s)``, rotated by the
    centreline's turn ``R(s)``: ``x = root + s u + q  ->  gamma(s) + R(s) q``. Lengths along the axis are kept exactly,
    cross-sections move rigidly, and lines along the tube at distance ``y`` from the axis in the bending plane change
    length by the factor ``1 - curvature * y``. That strain no smooth bend of a tube avoids (bending changes its
    Gaussian curvature), so it is kept small by thin joints and long blends instead.
    """
    V_tgt = V.copy()
    parts = _part_fields(V)
    for index, limb in enumerate(_LIMBS, start=1):
        # Membership fades from 1 to 0 across the fillet where the limb meets the torso, so the few fillet vertices
        # that lie past a joint's start move smoothly rather than tearing away from their neighbors.
        others = np.delete(parts, index, axis=0).min(axis=0)
        t = np.clip((others - parts[index]) / (2.0 * _MEMBERSHIP_WIDTH) + 0.5, 0.0, 1.0)
        weight = t * t * (3.0 - 2.0 * t)
        sel = weight > 0.0
        root, u = np.asarray(limb.root), _unit(limb.direction)
        rel = V[sel] - root
        s = rel @ u
        q = rel - s[:, None] * u
        sigma = np.linspace(0.0, max(s.max(), 0.0) + 1e-9, _TABLE)
        tangent = _limb_rotation(limb, sigma) @ u
        # Trapezoidal integral of the tangent; the table is fine enough that its error is far below the mesh's.
        steps = 0.5 * (tangent[1:] + tangent[:-1]) * (sigma[1] - sigma[0])
        gamma = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
        centre = np.stack([np.interp(s, sigma, gamma[:, d]) for d in range(3)], axis=1)
        centre = np.where((s < 0.0)[:, None], s[:, None] * u, centre)  # inside the torso the axis is straight
        bent = root + centre + np.einsum("nij,nj->ni", _limb_rotation(limb, s), q)
        V_tgt[sel] += weight[sel, None] * (bent - V[sel])
    return V_tgt


def _extremity_vertices(V: np.ndarray) -> np.ndarray:
    """``[n_limbs]`` index of each limb's outermost rest-pose vertex: hand, hand, foot, foot, tail tip, top of head.

    Args:
        V: ``[nv, 3]`` rest-pose vertices from `make_demo_pair`.
    """
    label = np.argmin(_part_fields(V), axis=0)
    tips = []
    for index, limb in enumerate(_LIMBS, start=1):
        s = (V - np.asarray(limb.root)) @ _unit(limb.direction)
        tips.append(np.argmax(np.where(label == index, s, -np.inf)))
    return np.array(tips, dtype=np.int64)
