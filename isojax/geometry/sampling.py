"""Stage 3 (Sec. 3): base vertices, the centres of patches of geodesic radius r.

A base is chosen among the unmarked vertices, every vertex within r of it is marked (a Dijkstra cut off at r), and
this repeats until no vertex is unmarked. Bases are therefore more than r apart and their patches (which may overlap)
cover the surface. Hands `Bases` (indices, radius, patch members) to the distance matrix and the curvature term.
`sample_pair` samples both shapes of a pair as a `MatchConfig` says, each on its own (seeds from `Seeds`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from typing import Literal

import numpy as np

from ..config import MatchConfig
from ..errors import ConfigError
from .geodesics import MeshGeodesics

__all__ = ["Bases", "sample_bases", "bases_for_count", "bases_from_vertices", "min_radius", "sample_pair",
           "sample_source", "sample_target", "sample_fine", "given_bases", "bases_key"]


@dataclasses.dataclass(frozen=True, eq=False)
class Bases:
    """Base vertices of one mesh and their patches.

    Attributes:
      base_idx: ``[n]`` vertex indices of the bases, in the order they were chosen.
      radius: the patch radius r, normalised by the mesh's maximum geodesic distance.
      patch_indptr: ``[n + 1]`` offsets into ``patch_indices`` (CSR layout).
      patch_indices: the vertices of patch ``i`` are ``patch_indices[patch_indptr[i]:patch_indptr[i + 1]]``.
      rule: the rule that chose the next base.
    """

    base_idx: np.ndarray
    radius: float
    patch_indptr: np.ndarray
    patch_indices: np.ndarray
    rule: str

    @property
    def n(self) -> int:
        return len(self.base_idx)

    def patch(self, i: int) -> np.ndarray:
        """Vertex indices within r of base ``i``."""
        return self.patch_indices[self.patch_indptr[i] : self.patch_indptr[i + 1]]


def min_radius(geo: MeshGeodesics) -> float:
    """The smallest patch radius isojax accepts on this mesh: its median edge length, normalised.

    Below it most patches hold their base alone, almost every vertex becomes a base, and distances in units of r blow
    up (D_iso in the hundreds of thousands of r at r = 1e-9): a radius finer than the mesh is refused, not warned
    about.
    """
    return float(np.median(geo.mesh.edge_lengths)) / geo.diameter


def _check_radius(geo: MeshGeodesics, radius) -> None:
    if not 0.0 < radius < 1.0:
        raise ConfigError(f"{geo.mesh.name}: radius={radius} must be in (0, 1) (a fraction of the maximum geodesic "
                          "distance; the paper uses about 0.1)")
    r_min = min_radius(geo)
    if radius < r_min:
        digits = 1 - math.floor(math.log10(r_min))  # two significant digits, rounded up: the suggestion is accepted
        raise ConfigError(
            f"{geo.mesh.name}: radius={radius:g} is finer than the mesh (its median edge is {r_min:.3g} of the maximum "
            "geodesic distance), so almost every vertex would be a base of a one-vertex patch; use a radius of at "
            f"least {math.ceil(r_min * 10**digits) / 10**digits:g} (the paper uses about 0.1) or ask for a count "
            "(--n-bases 50)"
        )


def sample_bases(
    geo: MeshGeodesics,
    radius: float,
    *,
    rule: Literal["random", "lowest", "fps"] = "random",
    seed: int = 0,
    min_bases: int = 2,
) -> Bases:
    """Base vertices with patches of normalised radius ``radius`` (Sec. 3).

    Args:
      geo: the mesh's `MeshGeodesics`.
      radius: patch radius as a fraction of the maximum geodesic distance.
      rule: how the next base is picked among the unmarked vertices: ``"random"`` (uniform, seeded), ``"lowest"`` (the
        lowest index: the paper's reproducible protocol; it depends on the vertex order) or ``"fps"`` (the unmarked
        vertex farthest from the bases so far; its full Dijkstra rows are cached and reused for the distance matrix).
        The first base is random for ``"random"`` and ``"fps"`` and vertex 0 for ``"lowest"``.
      seed: seed of the random choices.
      min_bases: raise `ConfigError` if fewer bases result.

    Returns:
      `Bases`.
    """
    _check_radius(geo, radius)
    r_abs = float(radius) * geo.diameter
    nv = geo.n_vertices
    rng = np.random.default_rng(seed)
    bases, patches = [], []
    if rule in ("random", "lowest"):
        # Walking a fixed order and skipping marked vertices picks, at each step, the first unmarked vertex of that
        # order: for a uniformly random order this is a uniform choice among the unmarked vertices.
        order = rng.permutation(nv) if rule == "random" else np.arange(nv)
        marked = np.zeros(nv, dtype=bool)
        pos = 0
        while True:
            while pos < nv and marked[order[pos]]:
                pos += 1
            if pos == nv:
                break
            b = int(order[pos])
            idx, _ = geo.ball(b, r_abs)
            marked[idx] = True
            bases.append(b)
            patches.append(idx)
    elif rule == "fps":
        b = int(rng.integers(nv))
        mind = np.full(nv, np.inf)
        while True:
            row = geo.rows([b])[0]
            np.minimum(mind, row, out=mind)
            bases.append(b)
            patches.append(np.flatnonzero(row <= r_abs))
            b = int(np.argmax(mind))
            if mind[b] <= r_abs:
                break
    else:
        raise ConfigError(f"sampling rule {rule!r} must be 'random', 'lowest' or 'fps'")
    if len(bases) < min_bases:
        raise ConfigError(
            f"{geo.mesh.name}: radius {radius:g} gives {len(bases)} base vertex(es), at least {min_bases} are needed; "
            "use a smaller radius (--radius, the paper uses about 0.1) or ask for a count (--n-bases 50)"
        )
    sizes = np.array([len(p) for p in patches], dtype=np.int64)
    indptr = np.concatenate([[0], np.cumsum(sizes)])
    return Bases(
        base_idx=np.asarray(bases, dtype=np.int64),
        radius=float(radius),
        patch_indptr=indptr,
        patch_indices=np.concatenate(patches).astype(np.int64),
        rule=rule,
    )


def bases_for_count(
    geo: MeshGeodesics,
    n_bases: int,
    *,
    rule: Literal["random", "lowest", "fps"] = "random",
    seed: int = 0,
    min_bases: int = 2,
    max_iter: int = 8,
) -> Bases:
    """Base vertices for about ``n_bases`` bases: the radius is searched, the rest is `sample_bases`.

    The count falls roughly as 1 / r^2, so each step rescales r by sqrt(count / n_bases), starting from the radius
    whose disc area is the mesh's area divided by ``n_bases``, and never goes below `min_radius`. It stops within 5% of
    the goal (or 1 base) and otherwise returns the closest of ``max_iter`` tries, with a warning when that is more than
    10% off.

    Raises:
      ConfigError: ``n_bases`` is below ``min_bases`` or above the mesh's vertex count.
    """
    if n_bases < min_bases:
        raise ConfigError(f"n_bases={n_bases} must be at least {min_bases}")
    if n_bases > geo.n_vertices:
        raise ConfigError(f"{geo.mesh.name}: n_bases={n_bases} is more than the mesh's {geo.n_vertices:,} vertices; "
                          "ask for fewer bases (the paper uses about 50)")
    r_min = max(1e-4, min_radius(geo))
    r = float(np.sqrt(geo.mesh.area / (np.pi * n_bases))) / geo.diameter
    best = None
    for _ in range(max_iter):
        r = float(np.clip(r, r_min, 0.99))
        b = sample_bases(geo, r, rule=rule, seed=seed, min_bases=1)
        if best is None or abs(b.n - n_bases) < abs(best.n - n_bases):
            best = b
        if abs(b.n - n_bases) <= max(1, 0.05 * n_bases):
            break
        r *= float(np.sqrt(b.n / n_bases))
    if best.n < min_bases:
        raise ConfigError(f"{geo.mesh.name}: no radius gives {n_bases} bases (got {best.n}); ask for more bases")
    if abs(best.n - n_bases) > max(1, 0.1 * n_bases):
        why = "the finest radius isojax accepts on this mesh gives no more" if best.n < n_bases else \
            "no radius found gives fewer"
        warnings.warn(f"{geo.mesh.name}: n_bases={n_bases} asked, {best.n} bases found (radius {best.radius:.3g}); "
                      f"{why}", stacklevel=2)
    return best


def bases_from_vertices(geo: MeshGeodesics, base_idx, radius: float) -> Bases:
    """`Bases` at given vertices (e.g. landmarks, or the images of another shape's bases), with patches of radius r.

    Args:
      geo: the mesh's `MeshGeodesics`.
      base_idx: ``[n]`` vertex indices of the mesh (loaded indices), distinct.
      radius: patch radius r (normalised); it sets the patches and the greedy's base neighbors.
    """
    base_idx = np.asarray(base_idx)
    if base_idx.ndim != 1 or (base_idx.size and base_idx.dtype.kind not in "iu"):
        raise ConfigError(f"{geo.mesh.name}: base vertices must be a 1-D array of integer vertex indices, got shape "
                          f"{base_idx.shape} and dtype {base_idx.dtype}; pass each base vertex's index once")
    base_idx = base_idx.astype(np.int64)
    _check_radius(geo, radius)
    if base_idx.size and (base_idx.min() < 0 or base_idx.max() >= geo.n_vertices):
        bad = base_idx.min() if base_idx.min() < 0 else base_idx.max()
        raise ConfigError(f"{geo.mesh.name}: base vertex {bad} is out of range for {geo.n_vertices} vertices; pass "
                          f"0-based vertex indices below {geo.n_vertices}")
    if len(np.unique(base_idx)) != len(base_idx):
        raise ConfigError(f"{geo.mesh.name}: the given base vertices repeat; pass each vertex once")
    r_abs = float(radius) * geo.diameter
    rows = geo.rows(base_idx)
    patches = [np.flatnonzero(row <= r_abs) for row in rows]
    indptr = np.concatenate([[0], np.cumsum([len(p) for p in patches])]).astype(np.int64)
    indices = np.concatenate(patches).astype(np.int64) if patches else np.zeros(0, np.int64)
    return Bases(base_idx=base_idx, radius=float(radius), patch_indptr=indptr, patch_indices=indices, rule="given")


def sample_pair(geo_src, geo_tgt, config: MatchConfig) -> tuple[Bases, Bases]:
    """Base vertices on both shapes (Sec. 3): the source's by ``config.radius`` (or ``n_bases``), the target's with
    the same radius, each shape sampled on its own."""
    b_src = sample_source(geo_src, config)
    return b_src, sample_target(geo_tgt, b_src.radius, config)


def sample_source(geo_src, config: MatchConfig) -> Bases:
    """The source's half of `sample_pair`: bases by ``config.radius`` (or ``n_bases``), seed `Seeds.source`."""
    need = config.k + 1  # the embedding needs more bases than eigenvectors
    seed = config.seeds.source
    if config.n_bases is not None:
        return bases_for_count(geo_src, config.n_bases, rule=config.sampling, seed=seed, min_bases=need)
    return sample_bases(geo_src, config.radius, rule=config.sampling, seed=seed, min_bases=need)


def sample_target(geo_tgt, radius: float, config: MatchConfig) -> Bases:
    """The target's half of `sample_pair`: the source's radius, independent choices (seed `Seeds.target`), as the
    paper samples each shape on its own."""
    return sample_bases(geo_tgt, radius, rule=config.sampling, seed=config.seeds.target, min_bases=config.k + 1)


def bases_key(config: MatchConfig, role: str, radius: float | None = None) -> str:
    """What chooses a shape's bases, as a JSON text (the key of `MeshGeodesics.memo` and of the disk cache): the
    sampling options of `sample_source` (``role="source"``), of `sample_target` at ``radius``, or of `sample_fine`
    (``"fine_source"``, ``"fine_target"``) at the coarse ``radius``."""
    d = dict(role=role, sampling=config.sampling, seed=config.seed, k=config.k, radius=radius)
    if role == "source":
        d.update(radius=float(config.radius), n_bases=config.n_bases)
    elif role.startswith("fine"):
        d.update(fine_factor=config.tracked.fine_factor, min_bases=config.tracked.min_fine_bases)
    return json.dumps(d, sort_keys=True)


def sample_fine(geo, radius: float, config: MatchConfig, role: str) -> Bases:
    """The tracked method's fine bases of one shape (``role``: ``"fine_source"`` or ``"fine_target"``):
    ``tracked.fine_factor`` times the coarse ``radius``, seeded by `Seeds.fine_source` / `Seeds.fine_target`, each
    shape on its own. Kept in ``geo.memo`` (`bases_key`), so a shape in many pairs, or prepared beforehand
    (`isojax.geometry.shapes.prepare_shape`), is sampled once."""
    key = bases_key(config, role, radius)
    memo = getattr(geo, "memo", None)
    if memo is not None and isinstance(memo.get(key), Bases):
        return memo[key]
    opts, seeds = config.tracked, config.seeds
    seed = seeds.fine_source if role == "fine_source" else seeds.fine_target
    b = sample_bases(geo, radius * opts.fine_factor, rule=config.sampling, seed=seed, min_bases=opts.min_fine_bases)
    if memo is not None:
        memo[key] = b
    return b


def given_bases(geo_src, geo_tgt, bases, config: MatchConfig) -> tuple[Bases, Bases]:
    """`Bases` at given ``(source_vertices, target_vertices)`` (input files' vertex order), checked."""
    if not (isinstance(bases, (tuple, list)) and len(bases) == 2):
        raise ConfigError(f"bases= {type(bases).__name__}: not a pair; pass (source_vertices, target_vertices), two "
                          "1-D integer arrays")
    out = []
    for geo, idx in zip((geo_src, geo_tgt), bases, strict=True):
        try:
            idx = np.asarray(idx)
        except (ValueError, TypeError):
            idx = None
        # Refused, not truncated or flattened: a float or 2-D array is almost always a mistake (coordinates, a pair).
        if idx is None or idx.ndim != 1 or (idx.size and idx.dtype.kind not in "iu"):
            what = "not an array" if idx is None else f"shape {idx.shape}, dtype {idx.dtype}"
            raise ConfigError(f"{geo.mesh.name}: the given base vertices ({what}) are not a 1-D array of integer "
                              "vertex indices; pass e.g. np.array([0, 17, 42]) for each shape")
        out.append(bases_from_vertices(geo, geo.mesh.from_file_index(idx, what="base vertex"), config.radius))
    if min(b.n for b in out) <= config.k:
        raise ConfigError(f"{min(b.n for b in out)} given bases is too few for a {config.k}-dimensional embedding; "
                          f"give at least {config.k + 1} on each shape (or lower k)")
    return out[0], out[1]
