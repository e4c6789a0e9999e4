"""Stage 1: read a triangle mesh (a file, a ``trimesh.Trimesh`` or ``(V, F)`` arrays) and validate it.

Hands a validated, read-only `Mesh` (one connected surface, input vertex order kept) to the geodesics stage, together
with `edge_graph`, the sparse edge-length graph that Dijkstra runs on.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import re
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import trimesh

from ..errors import ComponentError, MeshError, MeshFileError, NonManifoldError

__all__ = ["Mesh", "load_mesh", "edge_graph", "inverse_permutation"]

# A face counts as zero-area when its area is at most this fraction of the squared bounding-box diagonal.
_ZERO_AREA_RTOL = 1e-16
# How many offending items an error message lists.
_N_EXAMPLES = 5
_HINT_CONVERT = "check that it is a valid OFF, PLY, OBJ or STL triangle mesh (e.g. open it in MeshLab and re-export it)"
_HINT_OFF = "fix the file or re-export it (e.g. open it in MeshLab and save it as OFF)"
# Coordinates are refused beyond these: areas take fourth powers of coordinate differences, which overflow (or
# underflow) float64 near 1e77 (1e-77), and every check and distance would silently turn to inf or 0.
_MAX_COORDINATE = 1e50
_MIN_EXTENT = 1e-50


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
    """A validated triangle mesh: one connected surface, no degenerate faces, duplicate or unreferenced vertices.

    Build it with `load_mesh`, which runs the checks; the constructor itself checks nothing. Arrays are read-only, so
    a `Mesh` can be shared between pairs and caches. Equality and hashing are by identity (``eq=False``), which makes a
    `Mesh` usable as a cache key for per-mesh state such as geodesic rows.

    Attributes:
      vertices: ``[nv, 3]`` float64 vertex positions, C-contiguous, in the input's order (minus dropped vertices).
      faces: ``[nf, 3]`` int64 vertex indices of each triangle (into ``vertices``).
      name: what error messages call this mesh: the path as the caller gave it, ``"<array>"`` or ``"<trimesh>"``.
      vertex_index: ``[nv]`` int64, the index of each kept vertex in the input's vertex order, ascending. It is
        ``arange(nv)`` unless ``largest_component=True`` dropped vertices. `to_file_index` and `from_file_index`
        convert between the two orders.
      n_input_vertices: vertex count of the input before anything was dropped.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str
    vertex_index: np.ndarray
    n_input_vertices: int

    @property
    def n_vertices(self) -> int:
        """Number of vertices, ``nv``."""
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of triangles, ``nf``."""
        return int(self.faces.shape[0])

    @functools.cached_property
    def _edges_and_counts(self) -> tuple[np.ndarray, np.ndarray]:
        return _unique_edges(self.faces, self.n_vertices)

    @property
    def edges(self) -> np.ndarray:
        """``[ne, 2]`` int64 unique undirected edges, ``i < j``, sorted lexicographically."""
        return self._edges_and_counts[0]

    @functools.cached_property
    def edge_lengths(self) -> np.ndarray:
        """``[ne]`` float64 Euclidean length of each edge in `edges`."""
        e = self.edges
        return _readonly(np.linalg.norm(self.vertices[e[:, 0]] - self.vertices[e[:, 1]], axis=1))

    @functools.cached_property
    def face_areas(self) -> np.ndarray:
        """``[nf]`` float64 area of each triangle."""
        return _readonly(_face_areas(self.vertices, self.faces))

    @property
    def area(self) -> float:
        """Total surface area."""
        return float(self.face_areas.sum())

    @functools.cached_property
    def vertex_areas(self) -> np.ndarray:
        """``[nv]`` float64 barycentric vertex areas: a third of the area of each incident face. Sums to `area`."""
        w = np.repeat(self.face_areas / 3.0, 3)
        return _readonly(np.bincount(self.faces.ravel(), weights=w, minlength=self.n_vertices))

    @functools.cached_property
    def angle_defects(self) -> np.ndarray:
        """``[nv]`` float64 angle defect ``2*pi - sum of incident face angles``, the discrete Gaussian curvature.

        Sums to ``2*pi*chi`` on a closed surface (Gauss-Bonnet). Boundary vertices get the same formula (not
        ``pi - sum``), as trimesh's ``vertex_defects`` does.
        """
        V, F = self.vertices, self.faces
        v0, v1, v2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
        e01, e12, e20 = v1 - v0, v2 - v1, v0 - v2
        # Every corner's sine term is |cross| = 2 * area; atan2 stays accurate near 0 and pi, unlike arccos.
        dots = -np.stack([_rowdot(e20, e01), _rowdot(e01, e12), _rowdot(e12, e20)], axis=1)  # [nf, 3]
        angles = np.arctan2(2.0 * self.face_areas[:, None], dots)
        angle_sums = np.bincount(self.faces.ravel(), weights=angles.ravel(), minlength=self.n_vertices)
        return _readonly(2.0 * np.pi - angle_sums)

    @functools.cached_property
    def boundary_edges(self) -> np.ndarray:
        """``[nb, 2]`` int64 edges (``i < j``) with exactly one incident face; empty for a closed surface."""
        edges, counts = self._edges_and_counts
        return _readonly(edges[counts == 1])

    def to_file_index(self, idx) -> np.ndarray:
        """Indices into this mesh's vertices -> the same vertices' indices in the input file's order."""
        return self.vertex_index[np.asarray(idx, dtype=np.int64)]

    def from_file_index(self, idx, *, what: str = "vertex", dropped: str = "raise") -> np.ndarray:
        """File-order vertex indices -> indices into this mesh's vertices.

        Args:
          idx: integer indices in the input file's vertex order.
          what: names the indices in an error message (e.g. "base vertex").
          dropped: ``"raise"`` for an index of a vertex that ``largest_component=True`` dropped, or ``"-1"`` to
            return -1 for it.

        Raises:
          MeshError: an index is not a whole number in ``[0, n_input_vertices)``, or (``dropped="raise"``) names a
            dropped vertex.
        """
        a = np.asarray(idx)
        if a.size and a.dtype.kind not in "iu":
            raise MeshError(f"{self.name}: {what} indices have dtype {a.dtype} (e.g. {a.ravel()[0].item()!r}), not "
                            "integers; pass whole-number vertex indices (0-based)")
        if a.size and (a.min() < 0 or a.max() >= self.n_input_vertices):
            bad = a.min() if a.min() < 0 else a.max()
            raise MeshError(f"{self.name}: {what} index {bad} is not a vertex of this mesh (0-based indices below "
                            f"{self.n_input_vertices}); check that the indices belong to this file")
        lookup = np.full(self.n_input_vertices, -1, dtype=np.int64)
        lookup[self.vertex_index] = np.arange(self.n_vertices)
        out = lookup[a.astype(np.int64)]
        if dropped == "raise" and (out < 0).any():
            raise MeshError(f"{self.name}: {what} {int(a.ravel()[np.argmax(out.ravel() < 0)])} lies on a part of the "
                            "mesh that largest_component=True dropped; choose vertices on the largest component")
        return out

    def to_trimesh(self) -> trimesh.Trimesh:
        """A ``trimesh.Trimesh`` of copies of the arrays, built with ``process=False`` so the vertex order is kept."""
        return trimesh.Trimesh(vertices=self.vertices.copy(), faces=self.faces.copy(), process=False)


def inverse_permutation(order) -> np.ndarray:
    """``inv`` with ``inv[order[a]] = a``: where each old index went, for a reordering ``new a = old order[a]``."""
    order = np.asarray(order, dtype=np.int64)
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    return inv


def edge_graph(mesh: Mesh) -> scipy.sparse.csr_matrix:
    """The symmetric sparse graph of edge lengths that Dijkstra runs on.

    Every length is positive: `load_mesh` rejects duplicate vertices, so no edge has length zero. That matters because
    ``scipy.sparse.csgraph`` treats an explicitly stored zero as a missing edge, which would silently cut the graph.

    Args:
      mesh: a validated `Mesh`.

    Returns:
      ``[nv, nv]`` float64 csr matrix with ``G[i, j] = G[j, i] = |V[i] - V[j]|`` for every edge, both directions stored.
    """
    e, w = mesh.edges, mesh.edge_lengths
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    n = mesh.n_vertices
    return scipy.sparse.csr_matrix((np.concatenate([w, w]), (rows, cols)), shape=(n, n))


def load_mesh(
    source,
    *,
    name: str | None = None,
    largest_component: bool = False,
    allow_nonmanifold: bool = False,
) -> Mesh:
    """Read a triangle mesh and check that isojax can match it.

    OFF files are read by isojax itself (`_read_off`), strictly: the header's vertex and face counts must match the
    file, and every polygon is fan-triangulated from its first vertex (k - 2 triangles for k corners). Other formats
    are read with ``trimesh.load(path, process=False, maintain_order=True)``: trimesh's processing merges and reorders
    vertices, and its OBJ reader otherwise drops unreferenced vertices (shifting every later index), either of which
    would break a ground-truth vertex map; trimesh fan-triangulates their polygons the same way. Vertices are never
    reordered. A file that trimesh reads as a ``Scene`` is accepted only if every geometry in it is a
    ``Trimesh``; they are stacked in the scene's order, each with its scene transform applied. STL stores every
    triangle's corners separately, so an STL file always fails the duplicate-vertex check.

    Checks, in order (each raises a one-line ``"{name}: {problem}; {fix}"`` error):

    1. the file exists, is not empty and can be read (`MeshFileError`);
    2. it is a triangle mesh: faces exist, ``F`` is ``[m, 3]``, ``V`` is a non-empty ``[n, 3]`` (`MeshError`);
    3. coordinates are finite, at most 1e50 in absolute value, and the mesh is more than 1e-50 across (beyond that,
       squared lengths and areas overflow or underflow float64);
    4. face indices are whole numbers in ``[0, n)``;
    5. no degenerate face (a repeated vertex, or area <= 1e-16 * bbox diagonal**2: zero to double precision;
       slivers are kept, they do not change edge-graph distances);
    6. no two vertices at exactly the same position on a boundary (an unwelded seam; interior coincident vertices,
       where a closed surface touches itself, are kept);
    7. every vertex is used by a face (unless ``largest_component=True``, which drops unused ones);
    8. one connected component (`ComponentError`), or, with ``largest_component=True``, keep the one with the most
       faces (ties: most vertices, then lowest vertex index);
    9. no edge is shared by more than two faces (`NonManifoldError`; ``allow_nonmanifold=True`` warns instead).

    Checks 1-7 look at the whole input: duplicate vertices are checked before components are chosen because they
    usually mean a mesh split into loose triangles (as STL is), where "the largest component" would be one triangle.
    Boundaries (open surfaces) are allowed.

    Args:
      source: a path (``str`` or ``os.PathLike``) to any format trimesh reads (OFF, PLY, OBJ, STL, ...), a
        ``trimesh.Trimesh``, a ``(V, F)`` pair of array-likes (``[n, 3]`` coordinates, ``[m, 3]`` 0-based indices),
        or a `Mesh` (returned as is, renamed if ``name`` is given).
      name: what error messages and `Mesh.name` call the mesh; defaults to the path as given, ``"<array>"`` or
        ``"<trimesh>"``.
      largest_component: keep only the largest connected component and drop unreferenced vertices, instead of
        raising. `Mesh.vertex_index` records which input vertices were kept.
      allow_nonmanifold: warn about edges shared by more than two faces instead of raising.

    Returns:
      The validated `Mesh`, with the input's vertex order (minus dropped vertices).

    Raises:
      MeshFileError: the file is missing, a directory, empty, of an unknown format or unreadable.
      MeshError: the arrays fail checks 2-7.
      ComponentError: more than one connected component and ``largest_component=False``.
      NonManifoldError: non-manifold edges and ``allow_nonmanifold=False``.
    """
    if isinstance(source, Mesh):
        return source if name is None or name == source.name else dataclasses.replace(source, name=name)
    if isinstance(source, (str, os.PathLike)):
        label = name if name is not None else os.fspath(source)
        V, F = _read_file(Path(source), label)
    elif isinstance(source, trimesh.Trimesh):
        label = name if name is not None else "<trimesh>"
        V, F = source.vertices, source.faces
    elif isinstance(source, (tuple, list)) and len(source) == 2:
        label = name if name is not None else "<array>"
        V, F = source
    else:
        label = name if name is not None else "<input>"
        raise MeshError(
            f"{label}: cannot read a mesh from a {type(source).__name__}; "
            "pass a file path, a trimesh.Trimesh, a (V, F) pair of arrays or a Mesh"
        )
    is_stl = isinstance(source, (str, os.PathLike)) and Path(source).suffix.lower() == ".stl"
    return _validate(
        V, F, label, largest_component=largest_component, allow_nonmanifold=allow_nonmanifold, is_stl=is_stl
    )


def _read_file(path: Path, name: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Check 1: read ``path`` with trimesh; returns ``V`` and ``F`` (``None`` for a point cloud)."""
    if not path.exists():
        raise MeshFileError(f"{name}: no such file; check the path (relative paths start at {os.getcwd()})")
    if path.is_dir():
        raise MeshFileError(f"{name}: is a directory, not a mesh file; pass the path of an OFF, PLY, OBJ or STL file")
    if not path.is_file():  # a device, a pipe, a socket: reading one could block or never end
        raise MeshFileError(f"{name}: not a regular file (a device, pipe or socket); pass the path of an OFF, PLY, OBJ "
                            "or STL file")
    if path.stat().st_size == 0:
        raise MeshFileError(f"{name}: empty file (0 bytes); re-export or re-download the mesh")
    ext = path.suffix.lower().lstrip(".")
    if ext == "off":
        return _read_off(path, name)
    formats = trimesh.available_formats()
    if ext not in formats:
        what = f"'.{ext}' is not a mesh format trimesh reads" if ext else "no file extension to tell its format by"
        raise MeshFileError(f"{name}: {what}; convert it to OFF, PLY, OBJ or STL (or fix the extension)")
    try:
        loaded = trimesh.load(path, process=False, maintain_order=True)
    except Exception as e:  # trimesh's parsers raise anything (IndexError, KeyError, ...) on corrupt input
        lines = str(e).strip().splitlines()
        reason = (lines[0] if lines else "")[:120]
        raise MeshFileError(
            f"{name}: trimesh could not read it ({type(e).__name__}: {reason}); {_HINT_CONVERT}"
        ) from None

    if isinstance(loaded, trimesh.Scene):
        geoms = list(loaded.dump()) if loaded.geometry else []
        if not geoms:
            raise MeshFileError(f"{name}: the file holds no geometry; {_HINT_CONVERT}")
        if all(isinstance(g, trimesh.PointCloud) for g in geoms):
            return np.concatenate([g.vertices for g in geoms]), None
        if not all(isinstance(g, trimesh.Trimesh) for g in geoms):
            kinds = sorted({type(g).__name__ for g in geoms})
            raise MeshError(
                f"{name}: not a triangle mesh (trimesh read {', '.join(kinds)}); "
                "export the surface alone as a triangle mesh (OFF, PLY, OBJ or STL)"
            )
        loaded = geoms[0] if len(geoms) == 1 else trimesh.util.concatenate(geoms)
    if isinstance(loaded, trimesh.PointCloud):
        return loaded.vertices, None
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(
            f"{name}: not a triangle mesh (trimesh read a {type(loaded).__name__}); "
            "export the surface as a triangle mesh (OFF, PLY, OBJ or STL)"
        )
    return loaded.vertices, loaded.faces


_OFF_KEYWORD = re.compile(r"^(ST)?C?N?(4)?(n)?(OFF|off)$")


def _read_off(path: Path, name: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Check 1 for an OFF file: ``V`` ``[nv, 3]`` and fan-triangulated ``F`` (``None`` when it has no faces).

    The format: an optional keyword line (``OFF``, ``COFF``, ``NOFF``, ``STOFF``, ...; ``#`` starts a comment), the
    counts ``nv nf [ne]``, ``nv`` vertex lines ``x y z [more]`` and ``nf`` face lines ``k i_1 ... i_k [colour]``.
    Anything else is a `MeshFileError` naming the line: a count that is not what the file holds (a truncated file,
    extra lines), a face with fewer than 3 corners, a value that is not a number, the binary or 4-D variants.
    """
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as e:
        raise MeshFileError(f"{name}: cannot read it ({e.strerror}); check the file's permissions") from None
    lines = text.splitlines()
    if "#" in text:
        lines = [line.split("#", 1)[0] for line in lines]
    rows = [i for i, line in enumerate(lines) if line and not line.isspace()]  # non-blank lines, 0-based numbers

    def fail(i, problem):
        where = f"line {i + 1}: " if i is not None else ""
        raise MeshFileError(f"{name}: not a valid OFF file ({where}{problem}); {_HINT_OFF}")

    if not rows:
        fail(None, "no header: the file holds only comments or blank lines")
    head = lines[rows[0]].split()
    pos = 0
    keyword = _OFF_KEYWORD.match(head[0])
    if keyword:
        if keyword.group(2) or keyword.group(3):
            fail(rows[0], f"the {head[0]!r} variant, with 4-D or n-D vertices, which isojax does not read")
        if len(head) > 1 and head[1].upper() == "BINARY":
            fail(rows[0], "binary OFF, which isojax does not read: save the mesh as ASCII OFF")
        counts = head[1:]
        if not counts:
            pos = 1
            if len(rows) < 2:
                fail(rows[0], "the keyword is not followed by the counts line 'vertices faces edges'")
            counts = lines[rows[1]].split()
    elif head[0].lstrip("+-").isdigit():
        counts = head  # the keyword is optional
    else:
        fail(rows[0], f"it starts with {head[0][:20]!r}, not the OFF keyword")
    count_row = rows[pos]
    try:
        nv, nf = (int(c) for c in counts[:2])
        if len(counts) not in (2, 3) or nv < 0 or nf < 0 or (len(counts) == 3 and int(counts[2]) < 0):
            raise ValueError
    except ValueError:
        fail(count_row, f"the counts line {' '.join(counts)[:40]!r} must be 'vertices faces edges', three whole "
             "numbers")
    body = rows[pos + 1:]
    if nv == 0:
        fail(count_row, "the header announces no vertices")
    if len(body) < nv + nf:
        have_v, have_f = min(len(body), nv), max(len(body) - nv, 0)
        fail(None, f"its header announces {nv} vertices and {nf} faces but the file holds {have_v} vertex and "
             f"{have_f} face lines: the file is truncated or its counts are wrong")
    if len(body) > nv + nf:
        fail(body[nv + nf], f"{len(body) - nv - nf} more line(s) after the {nv} vertices and {nf} faces its header "
             "announces: its counts are wrong or the file holds extra data")

    vtok = [lines[i].split()[:3] for i in body[:nv]]
    try:
        V = np.array(vtok, dtype=np.float64)
        if V.shape != (nv, 3):
            raise ValueError
    except ValueError:
        for i, t in zip(body[:nv], vtok, strict=True):
            if len(t) < 3:
                fail(i, f"a vertex line holds {len(t)} value(s), not x y z")
            for x in t:
                try:
                    float(x)
                except ValueError:
                    fail(i, f"{x[:20]!r} is not a number")
        fail(None, "its vertex coordinates cannot be read as numbers")
    if nf == 0:
        return V, None

    ftok = [lines[i].split() for i in body[nv:]]
    if all(t[0] == "3" for t in ftok):  # the common case, all triangles: vectorised
        try:
            return V, np.array([t[1:4] for t in ftok], dtype=np.int64).reshape(nf, 3)
        except (ValueError, OverflowError):
            pass  # a short line or a bad index: found and named below
    F = []
    for i, t in zip(body[nv:], ftok, strict=True):
        try:
            k = int(t[0])
        except ValueError:
            fail(i, f"a face line must start with its number of corners, found {t[0][:20]!r}")
        if k < 3:
            fail(i, f"a face with {k} corner(s), but a face needs at least 3")
        if len(t) < 1 + k:
            fail(i, f"the face announces {k} corners but lists {len(t) - 1}")
        c = []
        for x in t[1:1 + k]:
            try:
                c.append(int(x))
            except ValueError:
                fail(i, f"face corners must be whole-number vertex indices, found {x[:20]!r}")
        if max(abs(x) for x in c) >= 2**62:
            fail(i, "a face corner index is far too large for any mesh")
        F.extend((c[0], c[j], c[j + 1]) for j in range(1, k - 1))  # a fan from the first corner
    return V, np.array(F, dtype=np.int64).reshape(-1, 3)


def _examples(items) -> str:
    """The first few items of a sequence, for an error message."""
    items = list(items)
    s = ", ".join(str(i) for i in items[:_N_EXAMPLES])
    return s + (", ..." if len(items) > _N_EXAMPLES else "")


def _as_vertices(V, name: str) -> np.ndarray:
    """Check 2 for ``V``: a non-empty ``[n, 3]`` real array, returned as C-contiguous float64 (a copy)."""
    try:
        V = np.asarray(V)
    except ValueError as e:  # ragged nested lists
        raise MeshError(
            f"{name}: vertices are not an [n, 3] array ({str(e).splitlines()[0][:100]}); "
            "pass V as a float array of shape [n, 3]"
        ) from None
    if V.dtype.kind not in "iuf":
        raise MeshError(f"{name}: vertex coordinates have dtype {V.dtype}; pass V as a float array of shape [n, 3]")
    if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] == 0:
        problem = "no vertices" if V.size == 0 else f"vertices have shape {V.shape}, expected [n, 3]"
        raise MeshError(f"{name}: {problem}; pass V as a float array of shape [n, 3] (x, y, z per vertex)")
    return np.array(V, dtype=np.float64, order="C", copy=True)


def _as_faces(F, name: str, n_vertices: int) -> np.ndarray:
    """Checks 2 and 4 for ``F``: an ``[m, 3]`` array of whole numbers, returned as int64 (a copy)."""
    if F is None:
        raise MeshError(
            f"{name}: a point cloud ({n_vertices} vertices, no faces); isojax needs a triangle mesh "
            "(reconstruct a surface first, e.g. screened Poisson in MeshLab or Open3D)"
        )
    F = np.asarray(F)
    if F.size == 0:
        raise MeshError(
            f"{name}: no faces, so a point cloud of {n_vertices} vertices; isojax needs a triangle mesh "
            "(reconstruct a surface first, e.g. screened Poisson in MeshLab or Open3D)"
        )
    if F.ndim != 2 or F.shape[1] != 3:
        if F.ndim == 2 and F.shape[1] == 4:
            fix = "split each quad into two triangles, e.g. trimesh.geometry.triangulate_quads(F)"
        else:
            fix = "pass F as an integer array of shape [m, 3] (three vertex indices per triangle)"
        raise MeshError(f"{name}: faces have shape {F.shape}, isojax needs triangles [m, 3]; {fix}")
    if np.issubdtype(F.dtype, np.integer):
        return F.astype(np.int64, copy=True)
    # Floats holding whole numbers (e.g. from np.loadtxt) are accepted; anything else is not an index array.
    if not np.issubdtype(F.dtype, np.floating):
        raise MeshError(f"{name}: face indices have dtype {F.dtype}; pass F as an integer array of shape [m, 3]")
    bad = ~(np.isfinite(F) & (F == np.round(F)))
    if bad.any():
        raise MeshError(
            f"{name}: {int(bad.any(axis=1).sum())} faces hold non-integer indices (e.g. faces "
            f"{_examples(np.flatnonzero(bad.any(axis=1)))}); pass F as an integer array of 0-based vertex indices"
        )
    return F.astype(np.int64)


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[m]`` row-wise dot products of ``[m, 3]`` arrays."""
    return np.einsum("ij,ij->i", a, b)


def _face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``[m]`` triangle areas of faces ``F`` ``[m, 3]`` over vertices ``V`` ``[n, 3]``."""
    v0 = V[F[:, 0]]
    a, b = V[F[:, 1]] - v0, V[F[:, 2]] - v0
    # Spelled out: np.cross and np.linalg.norm are several times slower on [m, 3] arrays.
    c = np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )
    return 0.5 * np.sqrt(_rowdot(c, c))


def _unique_edges(F: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges of faces ``F`` ``[m, 3]``.

    Returns:
      ``edges`` ``[ne, 2]`` int64 (``i < j``, lexicographically sorted, read-only) and ``counts`` ``[ne]`` int64, the
      number of faces that contain each edge.
    """
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    lo, hi = np.minimum(e[:, 0], e[:, 1]), np.maximum(e[:, 0], e[:, 1])
    # One int64 key per edge; sorting keys sorts the edges lexicographically (n_vertices**2 fits int64 for n < 3e9).
    keys, counts = np.unique(lo * np.int64(n_vertices) + hi, return_counts=True)
    edges = np.stack([keys // n_vertices, keys % n_vertices], axis=1)
    return _readonly(edges), _readonly(counts)


def _validate(V, F, name: str, *, largest_component: bool, allow_nonmanifold: bool, is_stl: bool = False) -> Mesh:
    """Checks 2-9 on raw arrays; see `load_mesh`. ``is_stl`` adds an STL hint to the duplicate-vertex error."""
    V = _as_vertices(V, name)
    n = V.shape[0]
    F = _as_faces(F, name, n)

    # 3. Coordinates.
    bad_v = ~np.isfinite(V).all(axis=1)
    if bad_v.any():
        raise MeshError(
            f"{name}: {int(bad_v.sum())} of {n} vertices have NaN or infinite coordinates (e.g. vertices "
            f"{_examples(np.flatnonzero(bad_v))}); fix or remove them (and the faces using them) before matching"
        )

    big = float(np.abs(V).max())
    if big > _MAX_COORDINATE:
        raise MeshError(
            f"{name}: coordinates as large as {big:.3g} (isojax's limit is {_MAX_COORDINATE:g}: squared lengths and "
            "areas would overflow double precision); rescale the mesh, e.g. to unit size, before matching"
        )
    extent = float(np.ptp(V, axis=0).max())
    if 0 < extent < _MIN_EXTENT:
        raise MeshError(
            f"{name}: the mesh is only {extent:.3g} across (isojax's limit is {_MIN_EXTENT:g}: areas would underflow "
            "double precision); rescale the mesh, e.g. to unit size, before matching"
        )

    # 4. Index range.
    f_min, f_max = int(F.min()), int(F.max())
    if f_min < 0 or f_max >= n:
        one_based = " (they look 1-based: subtract 1)" if f_min == 1 and f_max == n else ""
        raise MeshError(
            f"{name}: face indices out of range (min {f_min}, max {f_max}, but there are {n} vertices); "
            f"faces must hold 0-based vertex indices in [0, {n}){one_based}"
        )

    # 5. Degenerate faces.
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    bbox_diag2 = float(np.sum(np.ptp(V, axis=0) ** 2))
    degenerate = repeated | (_face_areas(V, F) <= _ZERO_AREA_RTOL * bbox_diag2)
    if degenerate.any():
        raise MeshError(
            f"{name}: {int(degenerate.sum())} degenerate faces (a repeated vertex or zero area), e.g. faces "
            f"{_examples(np.flatnonzero(degenerate))}; remove them before matching, e.g. with trimesh "
            "mesh.update_faces(mesh.nondegenerate_faces()), which keeps vertex indices"
        )

    # 6. Duplicate vertices: sort rows lexicographically and compare neighbors (== treats -0.0 and 0.0 as equal).
    # A coincident pair is an unwelded seam (an error) when either vertex lies on a boundary edge or is used by no
    # face; two interior vertices at one position are a point where a closed surface touches itself (some FAUST
    # remeshings have them), which Dijkstra on the edge graph handles, so they are kept.
    edges, counts = _unique_edges(F, n)
    on_seam = np.ones(n, dtype=bool)
    on_seam[F.ravel()] = False
    on_seam[edges[counts == 1].ravel()] = True
    order = np.lexsort((V[:, 2], V[:, 1], V[:, 0]))
    Vs = V[order]
    same = (Vs[1:] == Vs[:-1]).all(axis=1)
    same &= on_seam[order[:-1]] | on_seam[order[1:]]
    if same.any():
        # lexsort is stable, so each pair is already (lower index, higher index).
        pairs = np.stack([order[:-1][same], order[1:][same]], axis=1)
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
        stl = " (STL stores each triangle's corners separately, so prefer OFF, PLY or OBJ)" if is_stl else ""
        raise MeshError(
            f"{name}: {int(same.sum())} duplicate vertices (same coordinates as another vertex, on a boundary: an "
            f"unwelded seam), e.g. pairs {_examples(f'({i}, {j})' for i, j in pairs)}; merge them before "
            f"matching{stl}, e.g. with trimesh mesh.merge_vertices(), which changes vertex indices (remap any "
            "ground truth)"
        )

    # 7. Unreferenced vertices.
    referenced = np.zeros(n, dtype=bool)
    referenced[F.ravel()] = True
    n_unref = n - int(referenced.sum())
    if n_unref and not largest_component:
        raise MeshError(
            f"{name}: {n_unref} unreferenced vertices (used by no face), e.g. vertices "
            f"{_examples(np.flatnonzero(~referenced))}; remove them (trimesh mesh.remove_unreferenced_vertices(), "
            "which re-indexes) or pass largest_component=True / --largest-component to drop them"
        )

    # 8. Connected components, through faces (unreferenced vertices are singleton labels, not counted as surfaces).
    graph = scipy.sparse.csr_matrix((np.ones(len(edges), dtype=np.int8), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, labels = scipy.sparse.csgraph.connected_components(graph, directed=False)
    face_label = labels[F[:, 0]]
    comps, faces_per_comp = np.unique(face_label, return_counts=True)
    vertex_index = np.arange(n, dtype=np.int64)
    if len(comps) > 1 and not largest_component:
        sizes = np.sort(faces_per_comp)[::-1]
        raise ComponentError(
            f"{name}: {len(comps)} connected components (faces per component: {_examples(sizes)}); isojax needs one "
            "connected surface (pass largest_component=True / --largest-component to keep the largest)"
        )
    if len(comps) > 1 or n_unref:
        verts_per_comp = np.bincount(labels[referenced], minlength=labels.max() + 1)[comps]
        _, first_vertex = np.unique(labels, return_index=True)  # lowest vertex index of each label
        # Most faces, then most vertices, then the lowest vertex index (lexsort's last key is the primary one).
        best = comps[np.lexsort((first_vertex[comps], -verts_per_comp, -faces_per_comp))[0]]
        keep = referenced & (labels == best)
        vertex_index = np.flatnonzero(keep).astype(np.int64)
        # vertex_index is ascending, so the re-indexing is monotonic: kept edges stay i < j and sorted.
        new_index = np.full(n, -1, dtype=np.int64)
        new_index[vertex_index] = np.arange(len(vertex_index))
        F = new_index[F[face_label == best]]
        edge_keep = keep[edges[:, 0]]
        edges, counts = _readonly(new_index[edges[edge_keep]]), _readonly(counts[edge_keep])
        V = np.ascontiguousarray(V[vertex_index])

    # 9. Non-manifold edges (reported in the input's vertex indices).
    nonmanifold = counts > 2
    if nonmanifold.any():
        bad = vertex_index[edges[nonmanifold]]
        problem = (
            f"{name}: {int(nonmanifold.sum())} non-manifold edges (shared by more than two faces), e.g. "
            f"{_examples(f'({i}, {j})' for i, j in bad)}"
        )
        if not allow_nonmanifold:
            raise NonManifoldError(
                f"{problem}; repair the mesh (e.g. MeshLab 'Repair non Manifold Edges') or pass "
                "allow_nonmanifold=True / --allow-nonmanifold to proceed anyway"
            )
        warnings.warn(f"{problem}; proceeding because allow_nonmanifold=True", stacklevel=3)

    mesh = Mesh(
        vertices=_readonly(V),
        faces=_readonly(F),
        name=name,
        vertex_index=_readonly(vertex_index),
        n_input_vertices=n,
    )
    # The edge table was needed for the checks; seed Mesh.edges' cache with it rather than recompute it.
    mesh.__dict__["_edges_and_counts"] = (edges, counts)
    return mesh
