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
from ..mesh import inverse_permutation

__all__ = ["VertexMap", "identity_map", "load_pairs_file", "load_vts_pair", "read_vts", "parse_ground_truth",
           "in_loaded_indices", "true_images", "truth_distances"]


class VertexMap(NamedTuple):
    """Known correspondences: ``src[i]`` (source vertex) matches ``tgt[i]`` (target vertex), 0-based, file order."""

    src: np.ndarray
    tgt: np.ndarray
    description: str

    def permuted_target(self, order: np.ndarray) -> VertexMap:
        """The same map after the target's vertices were reordered: new vertex ``a`` is old vertex ``order[a]``."""
        return VertexMap(self.src, inverse_permutation(order)[self.tgt], self.description + " (target shuffled)")


def identity_map(n_vertices: int) -> VertexMap:
    """Vertex i matches vertex i (shapes with the same connectivity)."""
    idx = np.arange(n_vertices, dtype=np.int64)
    return VertexMap(idx, idx.copy(), "identity")


def _read_ints(path, what: str) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise GroundTruthError(f"{path}: {what} file not found; check the path")
    try:
        with open(path) as f:
            rows = [line.split() for line in f if line.strip() and not line.lstrip().startswith("#")]
        arr = np.array([[int(float(x)) if float(x).is_integer() else None for x in r] for r in rows], dtype=object)
    except (ValueError, OSError, UnicodeDecodeError, OverflowError) as e:
        raise GroundTruthError(f"{path}: not a {what} file of integers ({e}); fix or regenerate it") from None
    if arr.size == 0:
        raise GroundTruthError(f"{path}: empty {what} file; it must list one entry per line")
    if arr.ndim != 2 or any(v is None for v in arr.ravel()):
        raise GroundTruthError(f"{path}: every line of a {what} file must hold the same number of integers")
    if any(abs(v) >= 2**62 for v in arr.ravel()):
        raise GroundTruthError(f"{path}: a {what} index is far too large for any mesh; fix the file")
    return arr.astype(np.int64)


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
        # Only a string names a pair ("A.vts,B.vts"); a path to an existing file is a MAP.txt even with a comma.
        s = os.fspath(spec)
        is_pair = isinstance(spec, str) and "," in s and not os.path.isfile(s)
        gt = load_vts_pair(*s.split(",", 1)) if is_pair else load_pairs_file(s)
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
