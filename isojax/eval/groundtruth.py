"""Ground-truth vertex maps: identity, a ``MAP.txt`` of pairs, or a pair of ``.vts`` files.

A `VertexMap` lists known pairs (source vertex, target vertex) in the input files' own vertex order. `true_images`
turns it into the true image of any source vertex, extending a partial map by the nearest mapped source vertex.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import GroundTruthError
from ..geometry.mesh import inverse_permutation

__all__ = ["VertexMap", "identity_map", "load_pairs_file", "load_vts_pair", "read_vts", "parse_ground_truth",
           "ground_truth_files", "in_loaded_indices", "true_images", "truth_distances"]


class _VertexMapFields(NamedTuple):
    src: np.ndarray
    tgt: np.ndarray
    description: str


class VertexMap(_VertexMapFields):
    """Known correspondences: ``src[i]`` (source vertex) matches ``tgt[i]`` (target vertex), 0-based, file order.

    Checked when built: ``src`` and ``tgt`` are 1-D arrays of whole, non-negative numbers of the same non-zero length
    (stored as int64), so a negative index can never wrap round to the end of a mesh.

    Raises:
      GroundTruthError: the arrays are not such a pair (the message starts with ``description``).
    """

    __slots__ = ()

    def __new__(cls, src, tgt, description: str = "vertex map"):
        description = str(description)
        src, tgt = (_index_array(a, which, description) for a, which in ((src, "source"), (tgt, "target")))
        if len(src) != len(tgt):
            raise GroundTruthError(f"{description}: {len(src)} source vertices but {len(tgt)} target vertices; a "
                                   "vertex map pairs src[i] with tgt[i], so both must have the same length")
        if len(src) == 0:
            raise GroundTruthError(f"{description}: no pairs; a ground truth must list at least one (source vertex, "
                                   "target vertex) pair")
        return super().__new__(cls, src, tgt, description)

    def permuted_target(self, order: np.ndarray) -> VertexMap:
        """The same map after the target's vertices were reordered: new vertex ``a`` is old vertex ``order[a]``."""
        return VertexMap(self.src, inverse_permutation(order)[self.tgt], self.description + " (target shuffled)")


def _index_array(a, which: str, description: str) -> np.ndarray:
    """``a`` as a 1-D int64 array of non-negative whole numbers, or a GroundTruthError naming the map."""
    try:
        arr = np.asarray(a)
    except (ValueError, TypeError) as e:
        raise GroundTruthError(f"{description}: the {which} vertices are not an array ({str(e)[:80]}); pass a 1-D "
                               "integer array") from None
    if arr.ndim != 1:
        raise GroundTruthError(f"{description}: the {which} vertices have shape {arr.shape}; pass a 1-D integer array")
    if arr.dtype.kind == "f":
        bad = ~(np.isfinite(arr) & (arr == np.round(arr)))
        if bad.any():
            raise GroundTruthError(f"{description}: {which} vertex {arr[bad][0].item()!r} is not a whole number; "
                                   "pass integer vertex indices")
        if arr.size and np.abs(arr).max() >= 2**62:
            raise GroundTruthError(f"{description}: a {which} vertex index is far too large for any mesh; pass "
                                   "0-based vertex indices")
    elif arr.dtype.kind not in "iu" and arr.size:
        raise GroundTruthError(f"{description}: the {which} vertices have dtype {arr.dtype}; pass a 1-D integer array")
    arr = arr.astype(np.int64)
    if arr.size and arr.min() < 0:
        raise GroundTruthError(f"{description}: negative {which} vertex index {arr.min()}; vertex indices are 0-based "
                               "and non-negative")
    return arr


def identity_map(n_vertices: int) -> VertexMap:
    """Vertex i matches vertex i (shapes with the same connectivity)."""
    idx = np.arange(n_vertices, dtype=np.int64)
    return VertexMap(idx, idx.copy(), "identity")


def _read_ints(path, what: str) -> np.ndarray:
    """``[rows, cols]`` int64 from a text file of whole numbers (blank lines and ``#`` comments skipped).

    Every problem is a `GroundTruthError` naming the file, and the line for a bad value: not UTF-8 text, a value that
    is not a whole number (``1.5``, ``nan``, ``inf``, ``x``), rows of different lengths, no rows, an absurd index.
    """
    path = Path(path)
    if path.is_dir():
        raise GroundTruthError(f"{path}: is a directory, not a {what} file; pass the path of the file")
    if path.exists() and not path.is_file():
        raise GroundTruthError(f"{path}: not a regular file (a device, pipe or socket); pass the path of a {what} file")
    if not path.is_file():
        raise GroundTruthError(f"{path}: {what} file not found; check the path")
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as e:
        raise GroundTruthError(f"{path}: cannot read the {what} file ({e.strerror}); check its permissions") from None
    except UnicodeDecodeError:
        raise GroundTruthError(f"{path}: not a text file (not UTF-8); a {what} file lists vertex indices as text, "
                               "one entry per line") from None
    rows, width = [], None
    for number, line in enumerate(text.splitlines(), 1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        row = []
        for x in fields:
            try:
                v = float(x)
            except ValueError:
                v = None
            if v is None or not v.is_integer():
                raise GroundTruthError(f"{path}: line {number}: {x[:20]!r} is not a whole number; a {what} file "
                                       "holds integer vertex indices: fix or regenerate it")
            if abs(v) >= 2**62:
                raise GroundTruthError(f"{path}: line {number}: {x[:20]} is far too large for a vertex index; fix or "
                                       "regenerate the file")
            row.append(int(v))
        if width is None:
            width = len(row)
        elif len(row) != width:
            raise GroundTruthError(f"{path}: line {number} holds {len(row)} number(s), the first entry {width}; "
                                   f"every line of a {what} file must hold the same number of integers")
        rows.append(row)
    if not rows:
        raise GroundTruthError(f"{path}: empty {what} file; it must list one entry per line")
    return np.array(rows, dtype=np.int64)


def read_vts(path) -> np.ndarray:
    """A ``.vts`` file: one 1-based vertex index per line (the first column if there are more). Returns 0-based."""
    arr = _read_ints(path, ".vts")
    idx = arr[:, 0] - 1
    if idx.min() < 0:
        raise GroundTruthError(f"{path}: .vts indices are 1-based, found {idx.min() + 1}; fix the file")
    return idx


def load_vts_pair(src_vts, tgt_vts) -> VertexMap:
    """Line i of ``src_vts`` matches line i of ``tgt_vts`` (the TOSCA/FAUST convention)."""
    a, b = read_vts(src_vts), read_vts(tgt_vts)
    if len(a) != len(b):
        raise GroundTruthError(f"{src_vts}, {tgt_vts}: {len(a)} vs {len(b)} lines; the two .vts files of a pair must "
                               "have the same number of lines")
    return VertexMap(a, b, f"{os.path.basename(src_vts)},{os.path.basename(tgt_vts)}")


def load_pairs_file(path) -> VertexMap:
    """A ``MAP.txt``: one ``source_vertex target_vertex`` pair (0-based) per line, for any subset of source vertices."""
    arr = _read_ints(path, "vertex-map")
    if arr.shape[1] != 2:
        raise GroundTruthError(f"{path}: each line must be 'source_vertex target_vertex', found {arr.shape[1]} "
                               "columns")
    if arr.min() < 0:
        raise GroundTruthError(f"{path}: negative vertex index {arr.min()}; indices are 0-based")
    return VertexMap(arr[:, 0], arr[:, 1], os.path.basename(path))


def _vts_names(s: str) -> tuple[str, str]:
    """The two file names of ``"A.vts,B.vts"``. A comma may also sit inside a folder name: the split whose two files
    both exist is used, else the first comma."""
    cuts = [i for i, c in enumerate(s) if c == ","]
    both = [(s[:i], s[i + 1:]) for i in cuts if os.path.isfile(s[:i]) and os.path.isfile(s[i + 1:])]
    a, b = both[0] if len(both) == 1 else (s[:cuts[0]], s[cuts[0] + 1:])
    for which, name in (("first (source)", a), ("second (target)", b)):
        if not name.strip():
            raise GroundTruthError(f"ground truth {s!r}: the {which} .vts file name is empty; pass two files, "
                                   "SRC.vts,TGT.vts")
    return a, b


def ground_truth_files(spec) -> list[str]:
    """The files a ground-truth ``spec`` (as `parse_ground_truth` takes it) reads: none, a MAP.txt, or two .vts."""
    if spec is None or isinstance(spec, VertexMap) or (isinstance(spec, str) and spec == "identity"):
        return []
    if isinstance(spec, (tuple, list)) and len(spec) == 2:
        return [os.fspath(p) for p in spec]
    if isinstance(spec, (str, os.PathLike)):
        s = os.fspath(spec)
        # Only a string names a pair ("A.vts,B.vts"); a path to an existing file is a MAP.txt even with a comma.
        if isinstance(spec, str) and "," in s and not os.path.isfile(s):
            return list(_vts_names(s))
        return [s]
    return []


def parse_ground_truth(spec, n_src: int, n_tgt: int) -> VertexMap | None:
    """A ground truth from what a user passes: None, ``"identity"``, a MAP.txt path, ``"A.vts,B.vts"``, a pair of
    paths, or a `VertexMap`; checked against the meshes' vertex counts (in the files' own order)."""
    if spec is None:
        return None
    if isinstance(spec, VertexMap):
        gt = spec
    elif isinstance(spec, str) and spec == "identity":
        if n_src != n_tgt:
            raise GroundTruthError(f"ground truth 'identity' needs equal vertex counts, got {n_src} and {n_tgt}; pass "
                                   "a vertex map (MAP.txt or SRC.vts,TGT.vts)")
        gt = identity_map(n_src)
    elif isinstance(spec, (tuple, list)) and len(spec) == 2:
        gt = load_vts_pair(*spec)
    elif isinstance(spec, (str, os.PathLike)):
        if not os.fspath(spec).strip():
            raise GroundTruthError("ground truth '': an empty name; pass 'identity', MAP.txt or SRC.vts,TGT.vts")
        files = ground_truth_files(spec)
        gt = load_vts_pair(*files) if len(files) == 2 else load_pairs_file(files[0])
    else:
        raise GroundTruthError(f"ground truth {spec!r}: pass 'identity', MAP.txt or SRC.vts,TGT.vts")
    for name, idx, nv in (("source", gt.src, n_src), ("target", gt.tgt, n_tgt)):
        if idx.size and idx.max() >= nv:
            raise GroundTruthError(f"{gt.description}: {name} vertex {idx.max()} is past the {name} mesh's {nv} "
                                   "vertices; is the map for these meshes (and .vts files 1-based)?")
    return gt


def true_images(gt: VertexMap, geo_src, vertices=None) -> tuple[np.ndarray, np.ndarray]:
    """The true target vertex of each source vertex in ``vertices`` (default: all), in the loaded meshes' indices.

    A source vertex with no listed pair takes the image of its geodesically nearest listed vertex (one multi-source
    Dijkstra on the source); the returned distance to it (normalised) says how far that reaches (0 where listed).
    Repeated source entries keep their first pair.

    Args:
      gt: the map, already in the loaded meshes' vertex indices.
      geo_src: the source's `MeshGeodesics`.
      vertices: ``[s]`` source vertices, or None for all.

    Returns:
      ``(images, reach)``: ``[s]`` target vertices and ``[s]`` normalised distances to the listed vertex used.
    """
    src, first = np.unique(gt.src, return_index=True)
    tgt = gt.tgt[first]
    nv = geo_src.n_vertices
    vertices = np.arange(nv) if vertices is None else np.asarray(vertices, dtype=np.int64)
    if len(src) == nv:
        return tgt[vertices], np.zeros(len(vertices))
    which, dist = geo_src.nearest(src)
    return tgt[which[vertices]], dist[vertices]


def in_loaded_indices(gt: VertexMap, mesh_src, mesh_tgt) -> VertexMap:
    """Re-index a file-order map onto the loaded meshes (which may have dropped small components); pairs on dropped
    vertices are left out."""

    s = mesh_src.from_file_index(gt.src, what="ground-truth vertex", dropped="-1")
    t = mesh_tgt.from_file_index(gt.tgt, what="ground-truth vertex", dropped="-1")
    keep = (s >= 0) & (t >= 0)
    if not keep.any():
        raise GroundTruthError(f"{gt.description}: no ground-truth pair lies on the kept components of both meshes")
    return VertexMap(s[keep], t[keep], gt.description)


def truth_distances(spec, geo_src, geo_tgt, base_idx_src, base_idx_tgt) -> tuple[np.ndarray, np.ndarray, str]:
    """Distances from each source base's true image to every target base: what every ground-truth measure needs.

    Args:
      spec: anything `parse_ground_truth` takes, in the input files' vertex order.
      geo_src, geo_tgt: the shapes' `MeshGeodesics`.
      base_idx_src, base_idx_tgt: ``[n]``, ``[m]`` base vertices (loaded-mesh indices).

    Returns:
      ``(G, reach, description)``: ``[n, m]`` normalised target distances (float64), ``[n]`` normalised distance from
      each source base to the listed vertex whose image it takes (see `true_images`), and the map's description.
    """
    gt = parse_ground_truth(spec, geo_src.mesh.n_input_vertices, geo_tgt.mesh.n_input_vertices)
    gt = in_loaded_indices(gt, geo_src.mesh, geo_tgt.mesh)
    images, reach = true_images(gt, geo_src, base_idx_src)
    G = geo_tgt.rows(base_idx_tgt)[:, images].T / geo_tgt.diameter
    return G, reach, gt.description
