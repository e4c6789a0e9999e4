"""Stage 1, repairs: what `load_mesh` does with the defects real meshes carry, on raw arrays, before any stage.

Each step finds one kind of defect, and either repairs it (the default) or refuses it (``strict=True``, isojax's
behaviour before 0.3). A repair is recorded as a `Repair` (what was found; what isojax did), which `load_mesh` warns
about (`isojax.errors.IsojaxWarning`) and keeps on the `Mesh` for the report. Vertices are never reordered: a
repair drops faces, welds a vertex onto its twin, splits a vertex into copies that stand for it, or leaves vertices
out, and `RepairedArrays` says where each file vertex went.

    degenerate faces        (a repeated corner, zero area)              dropped
    duplicate vertices      (coincident, on a boundary: a seam)         welded to their twin
    non-manifold edges      (more than two faces)                       the faces that make them so dropped
    non-manifold vertices   (fans of faces meeting at one point)        split, one vertex per fan
    unreferenced vertices   (used by no face)                           left out (no image)
    several components                                                  the largest by area kept
    inconsistent winding                                                faces re-wound to one orientation
    boundaries              (holes, open borders)                       kept: matched as an open surface
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import NamedTuple

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from ..errors import ComponentError, MeshError, NonManifoldError

__all__ = ["Repair", "RepairedArrays", "repair_surface", "examples", "face_areas", "unique_edges"]

# A face counts as zero-area when its area is at most this fraction of the squared bounding-box diagonal.
_ZERO_AREA_RTOL = 1e-16
# How many offending items a message lists.
_N_EXAMPLES = 5


@dataclasses.dataclass(frozen=True)
class Repair:
    """One defect of an input and what isojax did about it.

    Attributes:
      kind: a stable name (``"degenerate_faces"``, ``"duplicate_vertices"``, ``"nonmanifold_edges"``,
        ``"nonmanifold_vertices"``, ``"unreferenced_vertices"``, ``"components"``, ``"winding"``, ``"boundaries"``,
        ``"duplicate_points"``).
      count: how many items had the defect (faces, vertices, edges, components, loops).
      found: what was found, e.g. ``"2 non-manifold edges (shared by more than two faces), e.g. (0, 1), (4, 9)"``.
      action: what isojax did, e.g. ``"dropped 2 faces so that each edge has at most two"``.
    """

    kind: str
    count: int
    found: str
    action: str

    def message(self, name: str) -> str:
        """The warning line: ``"{name}: {found}; {action}"``."""
        return f"{name}: {self.found}; {self.action}"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class RepairedArrays(NamedTuple):
    """A surface after `repair_surface`.

    Attributes:
      V: ``[nv, 3]`` float64 kept vertices: file vertices in file order, then copies made by splitting.
      F: ``[nf, 3]`` int64 faces into ``V``.
      vertex_index: ``[nv]`` the file vertex each kept vertex stands for.
      file_vertex: ``[n_input]`` the kept vertex each file vertex is matched as (-1: left out); a welded duplicate
        is matched as its twin.
      edges, counts: `unique_edges` of ``F``.
      repairs: the `Repair` records, in the order the steps ran.
    """

    V: np.ndarray
    F: np.ndarray
    vertex_index: np.ndarray
    file_vertex: np.ndarray
    edges: np.ndarray
    counts: np.ndarray
    repairs: tuple


def examples(items) -> str:
    """The first few items of a sequence, for a message."""
    items = list(items)
    s = ", ".join(str(i) for i in items[:_N_EXAMPLES])
    return s + (", ..." if len(items) > _N_EXAMPLES else "")


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``[m]`` triangle areas of faces ``F`` ``[m, 3]`` over vertices ``V`` ``[n, 3]``."""
    v0 = V[F[:, 0]]
    a, b = V[F[:, 1]] - v0, V[F[:, 2]] - v0
    # Spelled out: np.cross and np.linalg.norm are several times slower on [m, 3] arrays.
    c = np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                  a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)
    return 0.5 * np.sqrt(_rowdot(c, c))


def unique_edges(F: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges of faces ``F`` ``[m, 3]``: ``edges`` ``[ne, 2]`` int64 (``i < j``, sorted
    lexicographically) and ``counts`` ``[ne]``, the number of faces that contain each edge."""
    keys, counts = np.unique(_edge_keys(F, n_vertices), return_counts=True)
    return np.stack([keys // n_vertices, keys % n_vertices], axis=1), counts


def _edge_keys(F: np.ndarray, n: int) -> np.ndarray:
    """``[3m]`` one int64 key per half-edge (face f's edge c at row c * m + f), the same for both directions."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return np.minimum(e[:, 0], e[:, 1]) * np.int64(n) + np.maximum(e[:, 0], e[:, 1])


def _orphans(F_before: np.ndarray, F_after: np.ndarray, n: int) -> str:
    """A note on the vertices that dropping faces left unused (they get no image), or ""."""
    used_before = np.zeros(n, dtype=bool)
    used_before[F_before.ravel()] = True
    used_before[F_after.ravel()] = False
    k = int(used_before.sum())
    return f" (the {k} vertices only they used get no image)" if k else ""


def repair_surface(V: np.ndarray, F: np.ndarray, name: str, *, strict: bool, largest_component: bool,
                   allow_nonmanifold: bool, is_stl: bool = False) -> RepairedArrays:
    """Every repair of the module docstring on validated arrays (finite coordinates, indices in range).

    Args:
      V: ``[n, 3]`` float64; F: ``[m, 3]`` int64, ``m >= 1``.
      name: what messages call the input.
      strict: refuse each defect (one `MeshError`) instead of repairing it; ``largest_component`` and
        ``allow_nonmanifold`` then relax the component and non-manifold-edge refusals, as before 0.3. Boundaries are
        never refused.
      is_stl: add an STL hint to the duplicate-vertex refusal.
    """
    n = len(V)
    repairs: list[Repair] = []
    used_in_file = np.zeros(n, dtype=bool)
    used_in_file[F.ravel()] = True
    F = _degenerate(V, F, name, strict, repairs)
    F, twin = _weld(V, F, name, strict, is_stl, repairs)
    F = _nonmanifold_edges(V, F, name, strict, allow_nonmanifold, repairs)
    F, origin = _nonmanifold_vertices(F, n, name, strict, repairs)
    keep_file = _unreferenced(F, n, twin, used_in_file, name, strict, largest_component, repairs)
    keep, F = _largest_component(V[origin], F, len(origin), name, strict, largest_component, repairs)
    keep[:n] &= keep_file
    # Compact: kept vertices keep their order (file vertices first, then copies from splitting).
    new = np.full(len(origin), -1, dtype=np.int64)
    new[keep] = np.arange(int(keep.sum()))
    F = new[F]
    F = _winding(F, int(keep.sum()), name, strict, repairs)
    vertex_index = origin[keep]
    file_vertex = new[twin]  # a welded vertex is matched as its twin; the twin keeps its own index (origin[i] = i)
    edges, counts = unique_edges(F, len(vertex_index))
    _boundaries(edges, counts, len(vertex_index), repairs)
    return RepairedArrays(np.ascontiguousarray(V[vertex_index]), F, vertex_index, file_vertex, edges, counts,
                          tuple(repairs))


def _degenerate(V, F, name, strict, repairs) -> np.ndarray:
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    bbox_diag2 = float(np.sum(np.ptp(V, axis=0) ** 2))
    bad = repeated | (face_areas(V, F) <= _ZERO_AREA_RTOL * bbox_diag2)
    if not bad.any():
        return F
    found = (f"{int(bad.sum())} degenerate faces (a repeated vertex or zero area), e.g. faces "
             f"{examples(np.flatnonzero(bad))}")
    if strict:
        raise MeshError(f"{name}: {found}; remove them before matching, e.g. with trimesh "
                        "mesh.update_faces(mesh.nondegenerate_faces()), which keeps vertex indices (or leave out "
                        "strict to let isojax drop them)")
    out, closed = _close_t_junctions(V, F, bad & ~repeated)
    if len(out) == 0:
        raise MeshError(f"{name}: every face is degenerate (a repeated vertex or zero area); isojax needs a surface "
                        "(or pass the vertices alone to match them as a point cloud)")
    action = "dropped them" + (f" (and split the {closed} faces across their long edges, closing the T-junctions)"
                               if closed else "")
    repairs.append(Repair("degenerate_faces", int(bad.sum()), found, action + _orphans(F, out, len(V))))
    return out


def _close_t_junctions(V, F, flat) -> tuple[np.ndarray, int]:
    """Faces ``F`` without the degenerate ones. A flat face (distinct corners on one line) fills a T-junction: its
    middle corner m lies on its long edge (a, b); the other face on (a, b) is split at m into two, so that dropping
    the flat face leaves no slit. Returns the faces and how many were split."""
    bad = flat.copy()
    bad |= (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    keep = ~bad
    extra, split = [], 0
    if flat.any():
        good = np.flatnonzero(keep)
        keys = _edge_keys(F[good], len(V)).reshape(3, -1)  # [3, g]: edge c of good face t
        lookup: dict = {}
        for c in range(3):
            for t, k in zip(good.tolist(), keys[c].tolist(), strict=True):
                lookup.setdefault(k, []).append((t, c))
        for f in np.flatnonzero(flat):
            tri = F[f]
            lengths = [np.linalg.norm(V[tri[(c + 1) % 3]] - V[tri[(c + 2) % 3]]) for c in range(3)]
            c = int(np.argmax(lengths))  # corner c is the middle point, opposite the long edge
            m, a, b = (int(x) for x in (tri[c], tri[(c + 1) % 3], tri[(c + 2) % 3]))
            owners = [(t, e) for t, e in lookup.get(min(a, b) * len(V) + max(a, b), []) if keep[t]]
            if len(owners) != 1:
                continue
            t, e = owners[0]
            p, q, r = (int(x) for x in (F[t, e], F[t, (e + 1) % 3], F[t, (e + 2) % 3]))  # edge e runs p -> q
            keep[t] = False
            extra += [[p, m, r], [m, q, r]]
            split += 1
    out = F[keep]
    if extra:
        out = np.concatenate([out, np.asarray(extra, dtype=np.int64)])
    return out, split


def _weld(V, F, name, strict, is_stl, repairs) -> tuple[np.ndarray, np.ndarray]:
    """Coincident vertices where one is on a boundary or used by no face: an unwelded seam. Two interior vertices
    at one position are a point where a closed surface touches itself (some FAUST remeshings have them), which
    Dijkstra on the edge graph handles: they are kept apart. Returns the faces and ``twin`` ``[n]``: the vertex each
    vertex is matched as (itself unless welded)."""
    n = len(V)
    twin = np.arange(n, dtype=np.int64)
    edges, counts = unique_edges(F, n)
    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    on_seam = ~used
    on_seam[edges[counts == 1].ravel()] = True
    # Sort rows lexicographically and compare neighbours (V + 0.0 turns -0.0 into 0.0, so == and sorting agree).
    W = V + 0.0
    order = np.lexsort((W[:, 2], W[:, 1], W[:, 0]))
    Ws = W[order]
    same = (Ws[1:] == Ws[:-1]).all(axis=1)
    if not same.any():
        return F, twin
    group = np.concatenate([[0], np.cumsum(~same)])  # group id of each sorted vertex
    flagged = np.bincount(group, weights=on_seam[order], minlength=group[-1] + 1) > 0
    size = np.bincount(group)
    cand = (size[group] > 1) & flagged[group]
    if not cand.any():
        return F, twin
    # Each group's representative: its lowest-index vertex used by a face (else its lowest-index one); its seam
    # members (on a boundary or unused) are welded to it.
    members, gid = order[cand], group[cand]
    rank = np.lexsort((members, ~used[members], gid))
    members, gid = members[rank], gid[rank]
    first = np.r_[True, gid[1:] != gid[:-1]]
    rep = members[first][np.cumsum(first) - 1]
    weld = (members != rep) & on_seam[members]
    if not weld.any():
        return F, twin
    pairs = np.sort(np.stack([rep[weld], members[weld]], axis=1), axis=1)
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    k = int(weld.sum())
    found = (f"{k} duplicate vertices (same coordinates as another vertex, on a boundary: an unwelded seam), e.g. "
             f"pairs {examples(f'({i}, {j})' for i, j in pairs)}")
    if strict:
        stl = " (STL stores each triangle's corners separately, so prefer OFF, PLY or OBJ)" if is_stl else ""
        raise MeshError(f"{name}: {found}; merge them before matching{stl}, e.g. with trimesh mesh.merge_vertices(), "
                        "which changes vertex indices (remap any ground truth), or leave out strict to let isojax "
                        "weld them")
    twin[members[weld]] = rep[weld]
    repairs.append(Repair("duplicate_vertices", k, found, "welded each to its twin (both get the same image)"))
    return twin[F], twin


def _nonmanifold_edges(V, F, name, strict, allow_nonmanifold, repairs) -> np.ndarray:
    """Faces dropped until no edge has more than two: on each such edge, one face per round, the face whose loss
    opens the fewest new boundary edges (a flap's other edges are boundary edges already: it goes first), then the
    smallest, then the last in the file."""
    n = len(V)
    edges, counts = unique_edges(F, n)
    bad = counts > 2
    if not bad.any():
        return F
    found = (f"{int(bad.sum())} non-manifold edges (shared by more than two faces), e.g. "
             f"{examples(f'({i}, {j})' for i, j in edges[bad])}")
    if strict:
        if not allow_nonmanifold:
            raise NonManifoldError(f"{name}: {found}; repair the mesh (e.g. MeshLab 'Repair non Manifold Edges'), or "
                                   "pass allow_nonmanifold=True / --allow-nonmanifold to proceed anyway, or leave out "
                                   "strict to let isojax drop the faces that make them")
        warnings.warn(f"{name}: {found}; proceeding because allow_nonmanifold=True", stacklevel=4)
        return F
    m0, F0 = len(F), F
    alive = np.ones(len(F), dtype=bool)
    while True:
        Fa = F[alive]
        keys = _edge_keys(Fa, n).reshape(3, -1).T  # [m, 3] key of each face's edges
        _, inv, cnt = np.unique(keys, return_inverse=True, return_counts=True)
        c = cnt[inv.reshape(keys.shape)]  # [m, 3] faces on each of a face's edges
        on_bad = c > 2
        if not on_bad.any():
            break
        opens = (c == 2).sum(1) - (c == 1).sum(1)  # new boundary edges minus closed ones, if the face goes
        area = face_areas(V, Fa)
        fidx = np.flatnonzero(alive)
        rows, cols = np.nonzero(on_bad)
        ekey = keys[rows, cols]
        order = np.lexsort((-fidx[rows], area[rows], opens[rows], ekey))
        ekey, rows = ekey[order], rows[order]
        first = np.r_[True, ekey[1:] != ekey[:-1]]
        alive[fidx[rows[first]]] = False
    F = F[alive]
    repairs.append(Repair("nonmanifold_edges", int(bad.sum()), found,
                          f"dropped {m0 - len(F)} faces so that each edge has at most two" + _orphans(F0, F, n)))
    return F


def _nonmanifold_vertices(F, n, name, strict, repairs) -> tuple[np.ndarray, np.ndarray]:
    """Vertices whose faces form several fans (joined through no edge at the vertex) are split, one vertex per fan;
    the fan with the most faces keeps the index. Returns the faces and ``origin`` ``[n + copies]``, the file vertex
    each vertex stands for."""
    m = len(F)
    keys = _edge_keys(F, n)  # half-edge h = c * m + f runs F[f, c] -> F[f, (c + 1) % 3]
    h = np.arange(3 * m)
    f, c = h % m, h // m
    corner_u, corner_w = f * 3 + c, f * 3 + (c + 1) % 3
    u = F[f, c]
    lo_first = u <= F[f, (c + 1) % 3]
    corner_lo = np.where(lo_first, corner_u, corner_w)
    corner_hi = np.where(lo_first, corner_w, corner_u)
    order = np.argsort(keys, kind="stable")
    ks = keys[order]
    pair = np.flatnonzero(ks[1:] == ks[:-1])  # manifold edges: exactly two half-edges after `_nonmanifold_edges`
    a, b = order[pair], order[pair + 1]
    rows = np.concatenate([corner_lo[a], corner_hi[a]])
    cols = np.concatenate([corner_lo[b], corner_hi[b]])
    g = scipy.sparse.coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(3 * m, 3 * m))
    _, fan = scipy.sparse.csgraph.connected_components(g, directed=False)
    vert = F.ravel()  # corner 3 f + c is vertex F[f, c]
    key = vert * np.int64(3 * m) + fan
    uk, first, size = np.unique(key, return_index=True, return_counts=True)
    fans = np.stack([uk // (3 * m), uk % (3 * m)], axis=1)
    per_vertex = np.bincount(fans[:, 0], minlength=n)
    origin = np.arange(n, dtype=np.int64)
    if not (per_vertex > 1).any():
        return F, origin
    bad = np.flatnonzero(per_vertex > 1)
    found = (f"{len(bad)} non-manifold vertices (where separate fans of faces meet at one point), e.g. vertices "
             f"{examples(bad)}")
    if strict:
        raise MeshError(f"{name}: {found}; repair the mesh (e.g. MeshLab 'Repair non Manifold Vertices by splitting') "
                        "or leave out strict to let isojax split them")
    # The largest fan of each vertex keeps it; every other fan gets a new vertex (a copy standing for the same one).
    rank = np.lexsort((first, -size, fans[:, 0]))
    fans = fans[rank]
    keeps = np.r_[True, fans[1:, 0] != fans[:-1, 0]]
    extra = fans[~keeps]
    new_id = n + np.arange(len(extra))
    lookup = {(int(v), int(k)): int(i) for (v, k), i in zip(extra, new_id, strict=True)}
    flat = vert.copy()
    moved = np.isin(vert, extra[:, 0])
    for idx in np.flatnonzero(moved):
        flat[idx] = lookup.get((int(vert[idx]), int(fan[idx])), flat[idx])
    origin = np.concatenate([origin, extra[:, 0]])
    repairs.append(Repair("nonmanifold_vertices", len(bad), found,
                          f"split each into one vertex per fan ({len(extra)} copies; the file vertex takes the image "
                          "of its largest fan)"))
    return flat.reshape(-1, 3), origin


def _unreferenced(F, n, twin, used_in_file, name, strict, largest_component, repairs) -> np.ndarray:
    """``[n]`` bool: the file vertices still used by a face, or welded to one; the others are left out. Only those
    that no face of the file used are this repair's (vertices that dropped faces left unused are counted there)."""
    used = np.zeros(n, dtype=bool)
    used[F[F < n]] = True
    used |= used[twin]
    unused = np.flatnonzero(~used_in_file & (twin == np.arange(n)))
    if len(unused) == 0:
        return used
    found = f"{len(unused)} unreferenced vertices (used by no face), e.g. vertices {examples(unused)}"
    if strict and not largest_component:
        raise MeshError(f"{name}: {found}; remove them (trimesh mesh.remove_unreferenced_vertices(), which re-indexes) "
                        "or pass largest_component=True / --largest-component to drop them (or leave out strict)")
    repairs.append(Repair("unreferenced_vertices", len(unused), found, "left them out (they get no image: -1)"))
    return used


def _largest_component(V, F, n, name, strict, largest_component, repairs) -> tuple[np.ndarray, np.ndarray]:
    """``(keep [n] bool, F)``: the vertices and faces of the connected component (through faces) with the largest
    area (ties: the most faces, then the lowest vertex index)."""
    edges, _ = unique_edges(F, n)
    graph = scipy.sparse.coo_matrix((np.ones(len(edges), np.int8), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, labels = scipy.sparse.csgraph.connected_components(graph, directed=False)
    face_label = labels[F[:, 0]]
    comps, faces_per = np.unique(face_label, return_counts=True)
    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    if len(comps) == 1:
        return used, F
    area = np.bincount(face_label, weights=face_areas(V, F), minlength=labels.max() + 1)[comps]
    _, first_vertex = np.unique(labels, return_index=True)
    ranked = np.lexsort((first_vertex[comps], -faces_per, -area))
    best = comps[ranked[0]]
    share = area[ranked] / max(area.sum(), 1e-300)
    found = (f"{len(comps)} connected components (faces per component: {examples(faces_per[ranked])}; share of the "
             f"area: {examples(f'{100 * a:.3g}%' for a in share)})")
    if strict and not largest_component:
        raise ComponentError(f"{name}: {found}; isojax needs one connected surface (pass largest_component=True / "
                             "--largest-component to keep the largest, or leave out strict)")
    keep = used & (labels == best)
    dropped = int((used & ~keep).sum())
    repairs.append(Repair("components", len(comps), found, f"matched the largest by area; the other "
                          f"{dropped} vertices get no image (-1)"))
    return keep, F[face_label == best]


def _winding(F, n, name, strict, repairs) -> np.ndarray:
    """Faces re-wound so that every edge is run in opposite directions by its two faces (one orientation per
    connected surface; the larger set of faces keeps its winding)."""
    m = len(F)
    keys = _edge_keys(F, n)
    directed = np.concatenate([F[:, 0], F[:, 1], F[:, 2]]) < np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    order = np.argsort(keys, kind="stable")
    pair = _two_face_edges(keys[order])
    a, b = order[pair], order[pair + 1]
    same = directed[a] == directed[b]  # both faces run the edge the same way: their windings disagree
    if not same.any():
        return F
    found = f"{int(same.sum())} edges whose two faces are wound in opposite senses (inconsistent face orientation)"
    if strict:
        raise MeshError(f"{name}: {found}; re-orient the faces coherently (e.g. MeshLab 'Re-Orient all faces "
                        "coherently', trimesh.repair.fix_winding) or leave out strict to let isojax re-wind them")
    # Breadth-first over the faces: a face's flip is its parent's, toggled across a disagreeing edge.
    fa, fb = a % m, b % m
    pk = np.minimum(fa, fb) * np.int64(m) + np.maximum(fa, fb)
    pk_order = np.argsort(pk)
    g = scipy.sparse.coo_matrix((np.ones(len(fa), np.int8), (fa, fb)), shape=(m, m)).tocsr()
    _, comp = scipy.sparse.csgraph.connected_components(g, directed=False)
    flip = np.zeros(m, dtype=bool)
    for root in np.unique(comp, return_index=True)[1]:
        bfs, pred = scipy.sparse.csgraph.breadth_first_order(g, int(root), directed=False)
        child = bfs[1:]
        par = pred[child]
        key = np.minimum(child, par) * np.int64(m) + np.maximum(child, par)
        toggle = same[pk_order[np.searchsorted(pk[pk_order], key)]].tolist()
        fl = flip.tolist()  # a plain loop over lists: each face needs its parent's flip first
        for f, p, t in zip(child.tolist(), par.tolist(), toggle, strict=True):
            fl[f] = fl[p] ^ t
        flip = np.asarray(fl)
    for k in np.unique(comp):  # the larger side of each surface keeps its winding
        sel = comp == k
        if flip[sel].sum() * 2 > sel.sum():
            flip[sel] = ~flip[sel]
    F = F.copy()
    F[flip] = F[flip][:, ::-1]
    left = _winding_disagreements(F, n)
    action = f"re-wound {int(flip.sum())} faces to one orientation"
    if left:
        action += f" ({left} edges still disagree: the surface is not orientable, so orientation checks are unreliable)"
    repairs.append(Repair("winding", int(same.sum()), found, action))
    return F


def _winding_disagreements(F, n) -> int:
    keys = _edge_keys(F, n)
    directed = np.concatenate([F[:, 0], F[:, 1], F[:, 2]]) < np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    order = np.argsort(keys, kind="stable")
    pair = _two_face_edges(keys[order])
    return int((directed[order[pair]] == directed[order[pair + 1]]).sum())


def _two_face_edges(ks: np.ndarray) -> np.ndarray:
    """Positions p in sorted half-edge keys ``ks`` where ``ks[p] == ks[p + 1]`` is an edge of exactly two faces."""
    same = ks[1:] == ks[:-1]
    before = np.r_[False, same[:-1]]
    after = np.r_[same[1:], False]
    return np.flatnonzero(same & ~before & ~after)


def _boundaries(edges, counts, n, repairs) -> None:
    """Boundary loops are reported, not closed: geodesics go around a hole, and the Laplacian's natural
    (Neumann) condition holds on its rim."""
    b = edges[counts == 1]
    if len(b) == 0:
        return
    g = scipy.sparse.coo_matrix((np.ones(len(b), np.int8), (b[:, 0], b[:, 1])), shape=(n, n))
    _, labels = scipy.sparse.csgraph.connected_components(g, directed=False)
    loops = len(np.unique(labels[b[:, 0]]))
    repairs.append(Repair("boundaries", loops, f"{loops} boundary loops ({len(b)} boundary edges: holes or open "
                          "borders)", "matched as an open surface (geodesics go around them)"))
