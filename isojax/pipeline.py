"""`match`: load both shapes, sample their bases, run the configured method, and score the result if asked.

    load -> diameter -> sampling (Sec. 3) -> the method:  isojax.tracked.method.run  (the default)
                                                          isojax.paper.method.run    (MatchConfig.paper())
             -> with a ground truth: isojax.eval.scoring.score_result (after the method; it never sees it)

The methods sit below this module and the evaluation beside it; neither imports it.
"""

from __future__ import annotations

import dataclasses

from ._timing import StageTimer
from .config import MatchConfig
from .errors import ConfigError
from .eval.scoring import score_result
from .geometry.geodesics import MeshGeodesics
from .geometry.laplacian import one_blas_thread
from .geometry.mesh import as_point_cloud, load_mesh
from .geometry.sampling import given_bases, sample_pair
from .paper import method as paper
from .result import MatchResult
from .tracked import method as tracked

__all__ = ["match", "prepare", "with_repairs", "METHODS"]

#: ``config.method`` -> ``run(geo_src, geo_tgt, b_src, b_tgt, config, timer) -> MatchResult``.
METHODS = {"tracked": tracked.run, "paper": paper.run}


def match(source, target, config: MatchConfig = MatchConfig(), *, ground_truth=None, bases=None) -> MatchResult:
    """Correspondence between two nearly isometric shapes (Sahillioglu & Yemez 2010, and beyond it by default).

    Args:
      source, target: a mesh file path, a ``trimesh.Trimesh``, ``(V, F)`` arrays, a `Mesh`, or a `MeshGeodesics`
        (whose cached Dijkstra rows are then reused).
      config: `MatchConfig`; the default is the tracked method with a dense map, `MatchConfig.paper()` the paper's.
      ground_truth: optional: ``"identity"``, a MAP.txt path, ``"SRC.vts,TGT.vts"``, a pair of .vts paths or a
        `VertexMap`, in the input files' vertex order. The result is then scored against it
        (`MatchResult.ground_truth`); the method itself never sees it.
      bases: optional ``(source_vertices, target_vertices)`` to use as base vertices instead of sampling them (in
        the input files' vertex order); ``config.radius`` still sets the patches and the base neighbors.

    Returns:
      `MatchResult`.
    """
    _check_config(config)
    with one_blas_thread():  # BLAS on one thread: its idle threads spun on the cores the helper and JAX work on
        return _match(source, target, config, ground_truth, bases)


def _match(source, target, config: MatchConfig, ground_truth, bases) -> MatchResult:
    timer = StageTimer()
    with timer("load"):
        geo_src, geo_tgt = prepare(source, target, config)
    with timer("diameter"):  # the unit of every distance
        _ = geo_src.diameter, geo_tgt.diameter
    with timer("sampling"):  # Sec. 3
        b_src, b_tgt = sample_pair(geo_src, geo_tgt, config) if bases is None else \
            given_bases(geo_src, geo_tgt, bases, config)
    result = with_repairs(METHODS[config.method](geo_src, geo_tgt, b_src, b_tgt, config, timer), geo_src, geo_tgt)
    if ground_truth is not None:
        with timer("ground_truth"):
            result = score_result(result, geo_src, geo_tgt, ground_truth)
    return dataclasses.replace(result, timings=timer.totals())


def with_repairs(result: MatchResult, geo_src, geo_tgt) -> MatchResult:
    """``result`` with `MatchResult.repairs`: what the loader repaired in each shape (`isojax.load_mesh`)."""
    repairs = [dict(mesh=role, file=geo.mesh.name, **r.to_dict())
               for role, geo in (("source", geo_src), ("target", geo_tgt)) for r in geo.mesh.repairs]
    return dataclasses.replace(result, repairs=repairs)


def prepare(source, target, config: MatchConfig = MatchConfig(), *, workers: int | None = None):
    """Load and check both shapes and build their geodesic solvers; reuse them across many `match` calls.

    Args:
      source, target: anything `match` takes.
      config: its `MatchConfig.load_options` (``strict``, ...) apply to the loading.
      workers: Dijkstra worker processes for each new `MeshGeodesics` (see there; default none).

    A mesh paired with a point cloud is matched as the point cloud of its vertices (`as_point_cloud`, in its own
    file order): geodesics on a mesh's edges and on a cloud's graph differ by about 1% of the diameter (0.0108 on
    FAUST's tr_reg_003 at its bases), enough to confuse whole bodies: the first two FAUST pairs of
    ``benchmarks/bench_real_meshes.py points`` matched with the mesh's own geodesics were both confused.

    Returns:
      ``(geo_src, geo_tgt)``, `MeshGeodesics` (given ones are passed through).
    """
    _check_config(config)
    meshes = [x.mesh if isinstance(x, MeshGeodesics) else load_mesh(x, **config.load_options())
              for x in (source, target)]
    if meshes[0].is_point_cloud != meshes[1].is_point_cloud:
        meshes = [as_point_cloud(m) for m in meshes]
    return tuple(x if isinstance(x, MeshGeodesics) and x.mesh is m else MeshGeodesics(m, workers=workers)
                 for x, m in zip((source, target), meshes, strict=True))


def _check_config(config) -> None:
    if not isinstance(config, MatchConfig):
        raise ConfigError(f"config={config!r:.80}: not a MatchConfig; pass isojax.MatchConfig(...), e.g. "
                          "MatchConfig(radius=0.1)")
