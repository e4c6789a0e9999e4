"""Stage 1: read a triangle mesh or a point cloud (a file, a ``trimesh.Trimesh``, ``(V, F)`` arrays or ``[n, 3]``
points), repair what real meshes carry (`isojax.geometry.repair`) and refuse only what cannot be matched.

Hands a read-only `Mesh` (one connected surface or cloud, input vertex order kept) to the geodesics stage, together
with `edge_graph`, the sparse edge-length graph that Dijkstra runs on (a point cloud's: its local triangulations'
edges, `isojax.geometry.pointcloud`).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import re
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from ..errors import IsojaxWarning, MeshError, MeshFileError
from .repair import Repair, examples, face_areas, repair_surface, unique_edges

if TYPE_CHECKING:
    import trimesh

__all__ = ["Mesh", "load_mesh", "read_arrays", "as_point_cloud", "edge_graph", "inverse_permutation"]

_HINT_CONVERT = "check that it is a valid OFF, PLY, OBJ or STL triangle mesh (e.g. open it in MeshLab and re-export it)"
_HINT_OFF = "fix the file or re-export it (e.g. open it in MeshLab and save it as OFF)"
# Coordinates are refused beyond these: areas take fourth powers of coordinate differences, which overflow (or
# underflow) float64 near 1e77 (1e-77), and every check and distance would silently turn to inf or 0.
_MAX_COORDINATE = 1e50
_MIN_EXTENT = 1e-50
# The fewest distinct points of a point cloud (its local triangulations need neighbours).
_MIN_POINTS = 8


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
    """A matchable shape: one connected triangle surface (manifold, consistently wound, no degenerate faces), or one
    connected point cloud (``faces`` empty).

    Build it with `load_mesh`, which runs the checks and repairs; the constructor itself checks nothing. Arrays are
    read-only, so a `Mesh` can be shared between pairs and caches. Equality and hashing are by identity
    (``eq=False``), which makes a `Mesh` usable as a cache key for per-mesh state such as geodesic rows.

    Attributes:
      vertices: ``[nv, 3]`` float64 vertex positions, C-contiguous: the input's kept vertices in the input's order,
        then the copies made by splitting non-manifold vertices (if any).
      faces: ``[nf, 3]`` int64 vertex indices of each triangle (into ``vertices``); ``[0, 3]`` for a point cloud.
      name: what messages call this mesh: the path as the caller gave it, ``"<array>"`` or ``"<trimesh>"``.
      vertex_index: ``[nv]`` int64, the input vertex each vertex stands for: ``arange(nv)`` unless the loader left
        vertices out or split some (then ascending, followed by the copies' originals).
      n_input_vertices: vertex count of the input.
      file_vertex: ``[n_input_vertices]`` int64, the vertex each input vertex is matched as, -1 for one left out (an
        unreferenced vertex, a smaller component); a welded duplicate is matched as its twin. None: the inverse of
        ``vertex_index``.
      repairs: the `isojax.geometry.repair.Repair` records of what the loader repaired (each was warned about).
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str
    vertex_index: np.ndarray
    n_input_vertices: int
    file_vertex: np.ndarray | None = None
    repairs: tuple = ()

    def __post_init__(self):
        if self.file_vertex is None:
            lookup = np.full(self.n_input_vertices, -1, dtype=np.int64)
            lookup[self.vertex_index[::-1]] = np.arange(len(self.vertex_index))[::-1]
            object.__setattr__(self, "file_vertex", _readonly(lookup))

    @property
    def n_vertices(self) -> int:
        """Number of vertices, ``nv``."""
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of triangles, ``nf`` (0 for a point cloud)."""
        return int(self.faces.shape[0])

    @property
    def is_point_cloud(self) -> bool:
        """Whether this is a point cloud (vertices without faces)."""
        return self.n_faces == 0

    @functools.cached_property
    def cloud(self):
        """`isojax.geometry.pointcloud.PointCloudGeometry` of a point cloud (its graph, Laplacian, areas, normals)."""
        if not self.is_point_cloud:
            raise AttributeError(f"{self.name}: a triangle mesh, not a point cloud")
        from .pointcloud import PointCloudGeometry

        return PointCloudGeometry(self.vertices)

    @functools.cached_property
    def _edges_and_counts(self) -> tuple[np.ndarray, np.ndarray]:
        if self.is_point_cloud:
            e = self.cloud.edges
            return _readonly(e), _readonly(np.full(len(e), 2, dtype=np.int64))
        e, c = unique_edges(self.faces, self.n_vertices)
        return _readonly(e), _readonly(c)

    @property
    def edges(self) -> np.ndarray:
        """``[ne, 2]`` int64 unique undirected edges, ``i < j``, sorted lexicographically (a point cloud's: its
        geodesic graph's)."""
        return self._edges_and_counts[0]

    @functools.cached_property
    def edge_lengths(self) -> np.ndarray:
        """``[ne]`` float64 Euclidean length of each edge in `edges`."""
        e = self.edges
        return _readonly(np.linalg.norm(self.vertices[e[:, 0]] - self.vertices[e[:, 1]], axis=1))

    @functools.cached_property
    def face_areas(self) -> np.ndarray:
        """``[nf]`` float64 area of each triangle."""
        return _readonly(face_areas(self.vertices, self.faces))

    @property
    def area(self) -> float:
        """Total surface area (a point cloud's: the sum of its point areas)."""
        return float(self.vertex_areas.sum()) if self.is_point_cloud else float(self.face_areas.sum())

    @functools.cached_property
    def vertex_areas(self) -> np.ndarray:
        """``[nv]`` float64 barycentric vertex areas: a third of the area of each incident face. Sums to `area`. A
        point cloud's: robust-laplacian's lumped mass."""
        if self.is_point_cloud:
            return _readonly(self.cloud.mass.copy())
        w = np.repeat(self.face_areas / 3.0, 3)
        return _readonly(np.bincount(self.faces.ravel(), weights=w, minlength=self.n_vertices))

    @functools.cached_property
    def angle_defects(self) -> np.ndarray:
        """``[nv]`` float64 angle defect ``2*pi - sum of incident face angles``, the discrete Gaussian curvature.

        Sums to ``2*pi*chi`` on a closed surface (Gauss-Bonnet). Boundary vertices get the same formula (not
        ``pi - sum``), as trimesh's ``vertex_defects`` does. A point cloud's: Gaussian curvature from a local quadric
        times the point's area.
        """
        if self.is_point_cloud:
            return _readonly(self.cloud.angle_defects.copy())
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

    def to_file_order(self, values, fill=-1) -> np.ndarray:
        """``[n_input_vertices]``: a per-vertex array (``[nv, ...]``, this mesh's order) in the input file's order;
        each input vertex takes the value of the vertex it is matched as, ``fill`` where it was left out."""
        values = np.asarray(values)
        out = np.full((self.n_input_vertices, *values.shape[1:]), fill, dtype=values.dtype)
        ok = self.file_vertex >= 0
        out[ok] = values[self.file_vertex[ok]]
        return out

    def from_file_index(self, idx, *, what: str = "vertex", dropped: str = "raise") -> np.ndarray:
        """File-order vertex indices -> indices into this mesh's vertices.

        Args:
          idx: integer indices in the input file's vertex order.
          what: names the indices in an error message (e.g. "base vertex").
          dropped: ``"raise"`` for an index of a vertex the loader left out, or ``"-1"`` to return -1 for it.

        Raises:
          MeshError: an index is not a whole number in ``[0, n_input_vertices)``, or (``dropped="raise"``) names a
            vertex that was left out.
        """
        a = np.asarray(idx)
        if a.size and a.dtype.kind not in "iu":
            raise MeshError(f"{self.name}: {what} indices have dtype {a.dtype} (e.g. {a.ravel()[0].item()!r}), not "
                            "integers; pass whole-number vertex indices (0-based)")
        if a.size and (a.min() < 0 or a.max() >= self.n_input_vertices):
            bad = a.min() if a.min() < 0 else a.max()
            raise MeshError(f"{self.name}: {what} index {bad} is not a vertex of this mesh (0-based indices below "
                            f"{self.n_input_vertices}); check that the indices belong to this file")
        out = self.file_vertex[a.astype(np.int64)]
        if dropped == "raise" and (out < 0).any():
            raise MeshError(f"{self.name}: {what} {int(a.ravel()[np.argmax(out.ravel() < 0)])} lies on a part of the "
                            "mesh that the loader left out (an unreferenced vertex or a smaller component); choose "
                            "vertices on the part that is matched")
        return out

    def replace(self, **changes) -> Mesh:
        """A copy with some fields changed (``name``, ``repairs``); the arrays and what was computed from them (the
        edges, a point cloud's geometry) are shared."""
        new = dataclasses.replace(self, **changes)
        for key in ("_edges_and_counts", "cloud"):
            if key in self.__dict__:
                new.__dict__[key] = self.__dict__[key]
        return new

    def to_trimesh(self) -> trimesh.Trimesh | trimesh.PointCloud:
        """A ``trimesh.Trimesh`` of copies of the arrays, built with ``process=False`` so the vertex order is kept (a
        ``trimesh.PointCloud`` for a point cloud)."""
        import trimesh

        if self.is_point_cloud:
            return trimesh.PointCloud(self.vertices.copy())
        return trimesh.Trimesh(vertices=self.vertices.copy(), faces=self.faces.copy(), process=False)


def inverse_permutation(order) -> np.ndarray:
    """``inv`` with ``inv[order[a]] = a``: where each old index went, for a reordering ``new a = old order[a]``."""
    order = np.asarray(order, dtype=np.int64)
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    return inv


def edge_graph(mesh: Mesh) -> scipy.sparse.csr_matrix:
    """The symmetric sparse graph of edge lengths that Dijkstra runs on.

    Every length is positive: `load_mesh` welds coincident vertices on a seam (and coincident points of a cloud),
    and an interior edge between coincident vertices would border a zero-area face, which it drops. That matters
    because ``scipy.sparse.csgraph`` treats an explicitly stored zero as a missing edge, which would silently cut
    the graph.

    Args:
      mesh: a `Mesh`.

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
    strict: bool = False,
    largest_component: bool = False,
    allow_nonmanifold: bool = False,
) -> Mesh:
    """Read a triangle mesh or a point cloud, repair what can be repaired, and refuse only what cannot be matched.

    OFF files are read by isojax itself (`_read_off`), strictly: the header's vertex and face counts must match the
    file, and every polygon is fan-triangulated from its first vertex (k - 2 triangles for k corners). Other formats
    are read with ``trimesh.load(path, process=False, maintain_order=True)``: trimesh's processing merges and reorders
    vertices, and its OBJ reader otherwise drops unreferenced vertices (shifting every later index), either of which
    would break a ground-truth vertex map; trimesh fan-triangulates their polygons the same way. Vertices are never
    reordered, and the file is never changed. A file that trimesh reads as a ``Scene`` is accepted only if every
    geometry in it is a ``Trimesh`` (stacked in the scene's order, each with its scene transform applied) or every
    one a ``PointCloud``.

    Refused, each in one line ``"{name}: {problem}; {fix}"`` (whatever ``strict`` says):

    1. the file is missing, empty or unreadable (`MeshFileError`);
    2. it is neither a triangle mesh nor a point cloud: ``F`` is not ``[m, 3]``, ``V`` not a non-empty ``[n, 3]``;
    3. coordinates that are not finite, beyond 1e50 in absolute value, or a shape under 1e-50 across (beyond that,
       squared lengths and areas overflow or underflow float64);
    4. face indices that are not whole numbers in ``[0, n)``;
    5. a point cloud of fewer than 8 distinct points.

    Repaired (each repair warned about once, as an `isojax.errors.IsojaxWarning` ``"{name}: {what was found}; {what
    isojax did}"``, and kept in `Mesh.repairs`): degenerate faces, unwelded seams, non-manifold edges and vertices,
    unreferenced vertices, several components (the largest by area is matched; the others' vertices get no image),
    inconsistent winding; boundaries are reported and matched as an open surface (`isojax.geometry.repair`). A point
    cloud's coincident points are merged, and of its graph's components the largest is matched.

    Args:
      source: a path (``str`` or ``os.PathLike``) to any format trimesh reads (OFF, PLY, OBJ, STL, ...; a file with
        vertices and no faces is a point cloud), a ``trimesh.Trimesh`` or ``trimesh.PointCloud``, a ``(V, F)`` pair
        of array-likes (``[n, 3]`` coordinates, ``[m, 3]`` 0-based indices; ``F`` None or empty for a point cloud),
        an ``[n, 3]`` array of points, or a `Mesh` (returned as is, renamed if ``name`` is given).
      name: what messages and `Mesh.name` call the mesh; defaults to the path as given, ``"<array>"`` or
        ``"<trimesh>"``.
      strict: refuse every defect instead of repairing it (isojax's behaviour before 0.3): `MeshError`,
        `ComponentError` for several components, `NonManifoldError` for non-manifold edges. Boundaries are allowed.
      largest_component: with ``strict``, keep the largest component and drop unreferenced vertices instead of
        refusing them (without ``strict`` that is what happens anyway).
      allow_nonmanifold: with ``strict``, warn about non-manifold edges and keep them instead of refusing them
        (without ``strict`` their faces are repaired).

    Returns:
      The `Mesh`, in the input's vertex order (minus the vertices left out).

    Raises:
      MeshFileError: the file is missing, a directory, empty, of an unknown format or unreadable.
      MeshError: refusals 2-5, or with ``strict`` a defect.
    """
    if isinstance(source, Mesh):
        return source if name is None or name == source.name else source.replace(name=name)
    label, V, F = _arrays(source, name)
    is_stl = isinstance(source, (str, os.PathLike)) and Path(source).suffix.lower() == ".stl"
    mesh = _validate(V, F, label, strict=strict, largest_component=largest_component,
                     allow_nonmanifold=allow_nonmanifold, is_stl=is_stl)
    for r in mesh.repairs:
        warnings.warn(IsojaxWarning(r.message(label)), stacklevel=2)
    return mesh


def as_point_cloud(mesh: Mesh) -> Mesh:
    """A mesh's vertices as a point cloud (`load_mesh`'s point-cloud path), still in the mesh's file order: the same
    ``n_input_vertices``, every file vertex matched as the point its vertex became, the mesh's repairs kept (and any
    coincident vertices merged, silently: the mesh's own repairs are what its file needed)."""
    if mesh.is_point_cloud:
        return mesh
    cloud = _point_cloud(mesh.vertices, mesh.name, strict=False, largest_component=True)
    ok = mesh.file_vertex >= 0
    file_vertex = np.full(mesh.n_input_vertices, -1, dtype=np.int64)
    file_vertex[ok] = cloud.file_vertex[mesh.file_vertex[ok]]
    out = Mesh(vertices=cloud.vertices, faces=cloud.faces, name=mesh.name,
               vertex_index=_readonly(mesh.vertex_index[cloud.vertex_index]), n_input_vertices=mesh.n_input_vertices,
               file_vertex=_readonly(file_vertex), repairs=mesh.repairs)
    out.__dict__["cloud"] = cloud.cloud
    return out


def read_arrays(source, *, name: str | None = None) -> tuple[str, np.ndarray, np.ndarray | None]:
    """``(name, V, F)`` of a source exactly as `load_mesh` reads it, before any check or repair (``F`` None for a
    point cloud): to transform an input (e.g. shuffle it) and load the result as the file would be loaded."""
    if isinstance(source, Mesh):
        return source.name if name is None else name, source.vertices, source.faces
    return _arrays(source, name)


def _arrays(source, name):
    # trimesh is imported only where it is needed (0.4 s of a cold start): an OFF file has its own reader, and an
    # object cannot be a trimesh one unless trimesh was imported
    tm = sys.modules.get("trimesh")
    if isinstance(source, (str, os.PathLike)):
        label = name if name is not None else os.fspath(source)
        V, F = _read_file(Path(source), label)
    elif tm is not None and isinstance(source, tm.Trimesh):
        label = name if name is not None else "<trimesh>"
        V, F = source.vertices, source.faces
    elif tm is not None and isinstance(source, tm.PointCloud):
        label = name if name is not None else "<trimesh>"
        V, F = source.vertices, None
    elif isinstance(source, (tuple, list)) and len(source) == 2:
        label = name if name is not None else "<array>"
        V, F = source
    elif isinstance(source, np.ndarray) and source.ndim == 2:
        label = name if name is not None else "<array>"
        V, F = source, None
    else:
        label = name if name is not None else "<input>"
        raise MeshError(
            f"{label}: cannot read a mesh from a {type(source).__name__}; "
            "pass a file path, a trimesh.Trimesh, a (V, F) pair of arrays, an [n, 3] array of points or a Mesh"
        )
    return label, V, F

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
    import trimesh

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

    # The common case, one table of numbers each, read by NumPy's C parser: splitting every line in Python made tens
    # of thousands of lists, and the cyclic garbage collector then walked every object of the process (after a
    # match, JAX's), 0.25 s instead of 0.1 s to load a 5K pair. Anything else is read line by line and named below.
    V = _table([lines[i] for i in body[:nv]], np.float64, 3)
    if V is not None and nf == 0:
        return V[:, :3].copy(), None
    if V is not None:
        F = _table([lines[i] for i in body[nv:]], np.int64, 4)
        if F is not None and F.shape[1] == 4 and (F[:, 0] == 3).all():
            return V[:, :3].copy(), F[:, 1:4].copy()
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



def _table(lines: list[str], dtype, min_columns: int) -> np.ndarray | None:
    """``lines`` as one ``[len, c]`` table of numbers (``c >= min_columns``), or None when they are not one (a
    short line, a word, a row longer than another: the caller then reads them line by line)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a = np.loadtxt(lines, dtype=dtype, ndmin=2, comments=None)
    except (ValueError, OverflowError, TypeError):
        return None
    return a if a.shape == (len(lines), a.shape[1]) and a.shape[1] >= min_columns else None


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


def _as_faces(F, name: str, n_vertices: int) -> np.ndarray | None:
    """Checks 2 and 4 for ``F``: an ``[m, 3]`` array of whole numbers, returned as int64 (a copy); None for no faces
    (a point cloud)."""
    if F is None:
        return None
    F = np.asarray(F)
    if F.size == 0:
        return None  # a point cloud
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
            f"{examples(np.flatnonzero(bad.any(axis=1)))}); pass F as an integer array of 0-based vertex indices"
        )
    return F.astype(np.int64)


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[m]`` row-wise dot products of ``[m, 3]`` arrays."""
    return np.einsum("ij,ij->i", a, b)


def _validate(V, F, name: str, *, strict: bool, largest_component: bool, allow_nonmanifold: bool,
              is_stl: bool = False) -> Mesh:
    """Refusals 2-5 and the repairs on raw arrays; see `load_mesh`. ``is_stl`` adds an STL hint to a refusal."""
    V = _as_vertices(V, name)
    n = V.shape[0]
    F = _as_faces(F, name, n)

    # 3. Coordinates.
    bad_v = ~np.isfinite(V).all(axis=1)
    if bad_v.any():
        raise MeshError(
            f"{name}: {int(bad_v.sum())} of {n} vertices have NaN or infinite coordinates (e.g. vertices "
            f"{examples(np.flatnonzero(bad_v))}); fix or remove them (and the faces using them) before matching"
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
    if F is None:
        return _point_cloud(V, name, strict=strict, largest_component=largest_component)

    # 4. Index range.
    f_min, f_max = int(F.min()), int(F.max())
    if f_min < 0 or f_max >= n:
        one_based = " (they look 1-based: subtract 1)" if f_min == 1 and f_max == n else ""
        raise MeshError(
            f"{name}: face indices out of range (min {f_min}, max {f_max}, but there are {n} vertices); "
            f"faces must hold 0-based vertex indices in [0, {n}){one_based}"
        )

    r = repair_surface(V, F, name, strict=strict, largest_component=largest_component,
                       allow_nonmanifold=allow_nonmanifold, is_stl=is_stl)
    mesh = Mesh(vertices=_readonly(r.V), faces=_readonly(r.F), name=name, vertex_index=_readonly(r.vertex_index),
                n_input_vertices=n, file_vertex=_readonly(r.file_vertex), repairs=r.repairs)
    # The edge table was needed for the repairs; seed Mesh.edges' cache with it rather than recompute it.
    mesh.__dict__["_edges_and_counts"] = (_readonly(r.edges), _readonly(r.counts))
    return mesh


def _point_cloud(V: np.ndarray, name: str, *, strict: bool, largest_component: bool) -> Mesh:
    """A point cloud's `Mesh`: coincident points merged, the largest component of its graph kept."""
    from .pointcloud import PointCloudGeometry

    n = len(V)
    repairs = []
    W = V + 0.0  # -0.0 -> 0.0
    _, first, inverse = np.unique(W, axis=0, return_index=True, return_inverse=True)
    twin = first[inverse.ravel()].astype(np.int64)  # the lowest-index point at each position
    if len(first) < _MIN_POINTS:
        raise MeshError(f"{name}: a point cloud of {len(first)} distinct points; isojax needs at least {_MIN_POINTS} "
                        "(and a surface sampled densely enough to be matched)")
    dup = np.flatnonzero(twin != np.arange(n))
    if len(dup):
        found = (f"{len(dup)} duplicate points (same coordinates as another point), e.g. pairs "
                 f"{examples(f'({twin[i]}, {i})' for i in dup)}")
        if strict:
            raise MeshError(f"{name}: {found}; remove them before matching, or leave out strict to let isojax merge "
                            "them")
        repairs.append(Repair("duplicate_points", len(dup), found, "merged each with its twin (both get the same "
                              "image)"))
    keep = np.sort(first).astype(np.int64)
    cloud = PointCloudGeometry(np.ascontiguousarray(V[keep]))
    m = len(keep)
    e = cloud.edges
    g = scipy.sparse.coo_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(m, m))
    n_comp, labels = scipy.sparse.csgraph.connected_components(g, directed=False)
    if n_comp > 1:
        area = np.bincount(labels, weights=cloud.mass)
        ranked = np.argsort(-area, kind="stable")
        share = area[ranked] / area.sum()
        found = (f"{n_comp} separate groups of points (their local triangulations do not connect; points per group: "
                 f"{examples(np.bincount(labels)[ranked])}; share of the area: "
                 f"{examples(f'{100 * a:.3g}%' for a in share)})")
        if strict and not largest_component:
            raise MeshError(f"{name}: {found}; isojax needs one connected cloud (pass largest_component=True / "
                            "--largest-component to keep the largest, or leave out strict)")
        sel = labels == ranked[0]
        repairs.append(Repair("components", n_comp, found, f"matched the largest by area; the other "
                              f"{int((~sel).sum())} points get no image (-1)"))
        keep = keep[sel]
        cloud = PointCloudGeometry(np.ascontiguousarray(V[keep]))
    new = np.full(n, -1, dtype=np.int64)
    new[keep] = np.arange(len(keep))
    mesh = Mesh(vertices=_readonly(cloud.V), faces=_readonly(np.zeros((0, 3), dtype=np.int64)), name=name,
                vertex_index=_readonly(keep), n_input_vertices=n, file_vertex=_readonly(new[twin]),
                repairs=tuple(repairs))
    mesh.__dict__["cloud"] = cloud
    return mesh
