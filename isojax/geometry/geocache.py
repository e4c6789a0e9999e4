"""Geodesics on disk: one npz file per mesh, keyed by a content hash of its vertices and faces.

What `isojax.match_many` computes for a shape before any JAX stage (its diameter, its sampled bases with their
patches, the Dijkstra rows from those bases) is kept here, so a second run over the same meshes, or another machine
reading the same folder, skips Dijkstra. A changed mesh hashes to a new key. A file that fails any check (unreadable,
truncated, a checksum that does not match, another mesh's key) is recomputed with a warning and never trusted.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import warnings
from pathlib import Path

import numpy as np

from .._files import atomic_write
from .laplacian import Spectrum
from .pointcloud import N_NEIGHBORS
from .sampling import Bases

__all__ = ["FORMAT", "CacheWarning", "mesh_key", "ShapeState", "GeodesicCache"]

#: Version of the file layout; part of every key, so files of another layout are simply not found.
FORMAT = 1


class CacheWarning(UserWarning):
    """A geodesic cache file was corrupt (and is recomputed) or could not be written (and the run goes on)."""


def mesh_key(mesh) -> str:
    """32 hex digits of SHA-256 over the layout version, the shapes and the bytes of a `Mesh`'s vertices and faces
    (float64, int64, little-endian): the same surface in the same vertex order gives the same key on any machine. A
    point cloud's key also names how its graph is built (`isojax.geometry.pointcloud.N_NEIGHBORS`)."""
    V = np.ascontiguousarray(mesh.vertices, dtype="<f8")
    F = np.ascontiguousarray(mesh.faces, dtype="<i8")
    graph = f"cloud{N_NEIGHBORS}/" if mesh.n_faces == 0 else ""
    h = hashlib.sha256(f"isojax-geodesics/{FORMAT}/{V.shape}/{F.shape}/{graph}".encode())
    h.update(V.tobytes())
    h.update(F.tobytes())
    return h.hexdigest()[:32]


@dataclasses.dataclass
class ShapeState:
    """What is known of one shape's geodesics: everything a pair needs before the JAX stages.

    Attributes:
      key: `mesh_key` of the mesh.
      n_vertices: nv.
      diameter: `MeshGeodesics.diameter`, or None if not computed yet.
      sources: ``[s]`` int64 vertices whose full Dijkstra rows are in ``rows``.
      rows: ``[s, nv]`` float64 rows, mesh units.
      bases: ``{spec: Bases}`` sampled bases, keyed by a JSON text of what chose them
        (`isojax.geometry.shapes.bases_key`).
      spectra: ``{k: Spectrum}`` Laplace-Beltrami eigenpairs (`isojax.geometry.laplacian.spectrum`) of the tracked
        method.
    """

    key: str
    n_vertices: int
    diameter: float | None = None
    sources: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    rows: np.ndarray | None = None
    bases: dict = dataclasses.field(default_factory=dict)
    spectra: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if self.rows is None:
            self.rows = np.zeros((0, self.n_vertices))

    def add_rows(self, sources, rows) -> None:
        """Append rows for sources not held yet."""
        sources = np.asarray(sources, dtype=np.int64)
        new = ~np.isin(sources, self.sources)
        if new.any():
            self.sources = np.concatenate([self.sources, sources[new]])
            self.rows = np.concatenate([self.rows, np.asarray(rows, np.float64)[new]])


def _digest(meta: str, arrays: dict) -> str:
    h = hashlib.sha256(meta.encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"/{name}/{a.dtype.str}/{a.shape}/".encode())
        h.update(a.tobytes())
    return h.hexdigest()


class GeodesicCache:
    """A folder of ``KEY.npz`` files, one per mesh (`mesh_key`), each a `ShapeState`.

    Files are written atomically (`isojax._files.atomic_write`), so a reader never sees half a file; two processes
    writing the same mesh's file leave one complete file (either is correct). A folder that cannot be written is
    warned about once per file and the run goes on without it.

    Args:
      folder: created on the first write.
    """

    def __init__(self, folder):
        self.folder = Path(folder)

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.npz"

    def load(self, key: str, n_vertices: int) -> ShapeState | None:
        """The stored state of mesh ``key`` (``n_vertices`` vertices), or None if there is none or it is corrupt
        (with a `CacheWarning`; the caller recomputes and the next `save` replaces the file)."""
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            return self._read(path, key, n_vertices)
        except Exception as e:  # noqa: BLE001 - any failure means: do not trust the file
            warnings.warn(f"{path}: corrupt geodesic cache file ({type(e).__name__}: {' '.join(str(e).split())}); "
                          "recomputing it", CacheWarning, stacklevel=2)
            return None

    def _read(self, path: Path, key: str, n_vertices: int) -> ShapeState:
        with np.load(path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
        meta_text = str(arrays.pop("meta"))
        digest = str(arrays.pop("digest"))
        if _digest(meta_text, arrays) != digest:
            raise ValueError("checksum mismatch")
        meta = json.loads(meta_text)
        if meta.get("format") != FORMAT or meta.get("key") != key or meta.get("n_vertices") != n_vertices:
            raise ValueError(f"written for another mesh or layout ({meta.get('key')}, {meta.get('n_vertices')} "
                             f"vertices, format {meta.get('format')})")
        sources, rows = arrays["sources"].astype(np.int64), arrays["rows"]
        if rows.dtype != np.float64 or rows.shape != (len(sources), n_vertices):
            raise ValueError(f"rows of shape {rows.shape} for {len(sources)} sources")
        if len(sources) and (sources.min() < 0 or sources.max() >= n_vertices):
            raise ValueError("a row source is not a vertex")
        bases = {}
        for j, b in enumerate(meta["bases"]):
            idx, indptr, indices = (arrays[f"b{j}_{x}"].astype(np.int64) for x in ("idx", "indptr", "indices"))
            if len(indptr) != len(idx) + 1 or indptr[-1] != len(indices):
                raise ValueError(f"malformed bases {j}")
            bases[b["spec"]] = Bases(base_idx=idx, radius=float(b["radius"]), patch_indptr=indptr,
                                     patch_indices=indices, rule=b["rule"])
        d = meta["diameter"]
        if d is not None and not (np.isfinite(d) and d > 0):
            raise ValueError(f"diameter {d}")
        spectra = {}
        for k in meta.get("spectra", []):
            evals, evecs, mass = (arrays[f"s{k}_{x}"] for x in ("evals", "evecs", "mass"))
            if evecs.shape != (n_vertices, len(evals)) or mass.shape != (n_vertices,):
                raise ValueError(f"malformed spectrum {k}")
            spectra[int(k)] = Spectrum(evals, evecs, mass)
        return ShapeState(key, n_vertices, d, sources, rows, bases, spectra)

    def save(self, state: ShapeState) -> None:
        """Write ``state`` to its file (atomically); a failure to write is a `CacheWarning`, not an error."""
        arrays = {"sources": np.asarray(state.sources, np.int64), "rows": np.asarray(state.rows, np.float64)}
        bases = []
        for j, (spec, b) in enumerate(state.bases.items()):
            bases.append({"spec": spec, "radius": b.radius, "rule": b.rule})
            arrays.update({f"b{j}_idx": b.base_idx, f"b{j}_indptr": b.patch_indptr,
                           f"b{j}_indices": b.patch_indices})
        for k, sp in state.spectra.items():
            arrays.update({f"s{k}_evals": sp.evals, f"s{k}_evecs": sp.evecs, f"s{k}_mass": sp.mass})
        arrays = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
        meta = json.dumps({"format": FORMAT, "key": state.key, "n_vertices": state.n_vertices,
                           "diameter": state.diameter, "bases": bases, "spectra": sorted(state.spectra)})
        buf = io.BytesIO()
        np.savez(buf, meta=np.array(meta), digest=np.array(_digest(meta, arrays)), **arrays)
        try:
            os.makedirs(self.folder, exist_ok=True)
            atomic_write(self.path(state.key), buf.getvalue())
        except OSError as e:
            warnings.warn(f"{self.path(state.key)}: cannot write the geodesic cache ({e.strerror or e}); going on "
                          "without it", CacheWarning, stacklevel=2)
