"""The one frozen options object of the pipeline: the tracked method by default, the paper's as a preset.

`MatchConfig` holds everything that changes a map, and is written into every report; the CLI builds one from its
flags. `MatchConfig.paper()` (CLI: ``--preset paper``) is the paper's method exactly. The tracked method's own knobs
are one nested `TrackedOptions` (its choice weights a nested `ChoiceWeights`). Kernels get their options once, as the
small static NamedTuples `SpectralOptions` and `GreedyOptions`, and every random draw takes its seed from `Seeds`.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import typing
from typing import Literal, NamedTuple

from .errors import ConfigError

__all__ = ["MatchConfig", "TrackedOptions", "ChoiceWeights", "SpectralOptions", "GreedyOptions", "Seeds"]

Sampling = Literal["random", "lowest", "fps"]
AssignmentCost = Literal["l2", "l2+curvature"]
AssignmentSolver = Literal["scipy", "jax"]
Greedy = Literal["sequential", "batched", "off"]
Moves = Literal["paper", "swap"]
Flips = Literal["paper", "orientation"]
Soft = Literal["off", "initial", "refine"]
Method = Literal["tracked", "paper"]

# ---------------------------------------------------------------------------------------------------------------------
# Validation: one rule per field. A rule is called with (name, value) and returns the normalised value or raises a
# one-line ConfigError "name=value: problem; fix". A new field needs a rule here (MatchConfig refuses to build
# without one).


def _fail(name: str, value, problem: str, why: str):
    raise ConfigError(f"{name}={value!r}: {problem}" + (f"; {why}" if why else ""))


def _scalar(value, kinds: str):
    """``value`` if it is a real scalar whose dtype kind is one of ``kinds`` ("i", "u", "f", "b"): a Python or NumPy
    number, or a 0-d NumPy/JAX array; else None. A bool is a number only for ``"b"``. (No NumPy import: the CLI
    builds a MatchConfig before anything slow.)"""
    if isinstance(value, bool):
        return value if "b" in kinds else None
    if isinstance(value, numbers.Integral):
        return value if "i" in kinds else None
    if isinstance(value, numbers.Real):
        return value if "f" in kinds else None
    dtype, shape = getattr(value, "dtype", None), getattr(value, "shape", None)
    if shape == () and getattr(dtype, "kind", None) in tuple(kinds):
        return value
    return None


def _interval(lo, hi, lo_open: bool, hi_open: bool) -> str:
    if hi is None:
        return f"{'above' if lo_open else 'at least'} {lo:g}"
    return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def _real(lo=None, hi=None, *, lo_open=False, hi_open=False, optional=False, why=""):
    def rule(name, value):
        if optional and value is None:
            return None
        a = _scalar(value, "iuf")
        if a is None:
            _fail(name, value, "must be a number" + (" or None" if optional else ""), why)
        x = float(a)
        if not math.isfinite(x):
            _fail(name, value, "must be a finite number", why)
        if lo is not None and (x < lo or (lo_open and x == lo)) or hi is not None and (x > hi or (hi_open and x == hi)):
            _fail(name, value, f"must be {_interval(lo, hi, lo_open, hi_open)}", why)
        return x

    return rule


def _int(lo=None, hi=None, *, optional=False, why=""):
    def rule(name, value):
        if optional and value is None:
            return None
        a = _scalar(value, "iu")
        if a is None:
            _fail(name, value, "must be a whole number (an int)" + (" or None" if optional else ""), why)
        n = int(a)
        if (lo is not None and n < lo) or (hi is not None and n > hi):
            span = f"at least {lo}" if hi is None else f"in {lo}..{hi}"
            _fail(name, value, f"must be {span}", why)
        return n

    return rule


def _choice(literal):
    options = typing.get_args(literal)

    def rule(name, value):
        if not isinstance(value, str) or value not in options:
            _fail(name, value, "must be " + " or ".join(", ".join(repr(o) for o in options).rsplit(", ", 1)), "")
        return str(value)

    return rule


def _flag(name, value):
    if _scalar(value, "b") is None:
        _fail(name, value, "must be True or False", "")
    return bool(value)


def _weights(name, value):
    why = "pass two non-negative weights (w1, w2), not both 0 (the paper: (0.5, 0.5))"
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        _fail(name, value, "must be a pair of numbers", why)
    w = []
    for v in value:
        a = _scalar(v, "iuf")
        if a is None or not math.isfinite(float(a)) or float(a) < 0:
            _fail(name, value, f"{v!r} is not a finite non-negative number", why)
        w.append(float(a))
    if sum(w) == 0:
        _fail(name, value, "both weights are 0", why)
    return tuple(w)


def _nested(cls, example: str):
    """A nested options object: an instance of ``cls``, or a dict of its fields (as a report stores it)."""
    def rule(name, value):
        if isinstance(value, cls):
            return value
        if isinstance(value, dict):
            unknown = sorted(set(value) - {f.name for f in dataclasses.fields(cls)})
            if unknown:
                _fail(name, value, f"unknown option(s) {', '.join(unknown)}", f"pass {example}")
            return cls(**value)
        _fail(name, value, f"must be a {cls.__name__}", f"pass {example}")

    return rule


def _ints(n: int, lo: int, why: str):
    def rule(name, value):
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != n:
            _fail(name, value, f"must be {n} whole numbers", why)
        return tuple(_int(lo, why=why)(name, v) for v in value)

    return rule


def _schedule(name, value):
    why = "ZoomOut's (k_init, k_final, step), e.g. (10, 80, 5)"
    k_init, k_final, step = _ints(3, 1, why)(name, value)
    if k_init > k_final:
        _fail(name, value, "k_init is above k_final", why)
    return k_init, k_final, step


class SpectralOptions(NamedTuple):
    """The static options of `isojax.stages.batch.spectral_stage` (``spectral_stage(..., **opts._asdict())``)."""

    k: int
    sigma: float
    n_candidates: int
    chunk: int
    weights: tuple[float, float]


class GreedyOptions(NamedTuple):
    """The options of `isojax.stages.batch.refine_stage` and `isojax.stages.greedy.greedy` besides the cutoff."""

    tol: float
    mode: str
    moves: str
    max_sweeps: int
    max_neighbors: int
    max_ties: int


class Seeds(NamedTuple):
    """Every seed a match uses, derived from ``MatchConfig.seed`` in this one place (the offsets keep each draw
    independent of the others: both shapes are sampled on their own, as the paper samples them).

    Attributes:
      source, target: the coarse bases of each shape (Sec. 3).
      fine_source, fine_target: the tracked method's fine bases (r / 2).
      subsample: the source vertices ZoomOut's iterations search.
      probes: the source vertices the local-rigidity evidence is measured at.
    """

    source: int
    target: int
    fine_source: int
    fine_target: int
    subsample: int
    probes: int

    @classmethod
    def from_seed(cls, seed: int) -> Seeds:
        return cls(source=seed, target=seed + 1, fine_source=seed + 100, fine_target=seed + 101, subsample=seed,
                   probes=seed + 7)


@dataclasses.dataclass(frozen=True)
class ChoiceWeights:
    """How the dense-level evidence is combined in the tracked method's choice among hypotheses: the weight of each
    term's relative excess over the best survivor (`isojax.tracked.choice.choose`; 0 leaves a term out).

    The defaults were chosen leave one group out on 492 recorded runs (the 144 of docs/results.md section 0, 48 harder
    ones, 300 FAUST runs across its two subjects; `benchmarks/choice_weights.py`, docs/results.md section 0, "The
    choice's weights"): the local rigidity, the WKS disagreement and, twice, its median, chosen by 7 of the 10 folds.
    Before the median terms the five mean terms weighed 1 each: held out, 40 of the 492 runs confused against 54.
    """

    spectral_residual: float = 0.0
    commutativity: float = 0.0
    rigidity: float = 1.0
    wks: float = 1.0
    curvature: float = 0.0
    rigidity_median: float = 0.0
    wks_median: float = 2.0
    curvature_median: float = 0.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _real(0.0, why="a non-negative weight of an evidence term")(
                f"weights.{f.name}", getattr(self, f.name)))
        if not any(dataclasses.astuple(self)):
            raise ConfigError("weights: every weight is 0; give at least one evidence term a positive weight")

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class TrackedOptions:
    """The knobs of the tracked (default) method, `isojax.tracked`. Lengths are in units of the coarse patch radius
    r unless they say otherwise. Counts of vertices are counts at the source mesh's resolution: the counts of TARGET
    vertices searched around an image (``refine_candidates``, ``zoomout_neighbors``) are scaled by
    n_target / n_source (`target_count`), so that they cover the same part of the surface when the target is finer
    or coarser than the source; the counts of source vertices sampled for a statistic (``zoomout_subsample``,
    ``probes``) are sample sizes and do not scale (docs/results.md, "Different resolutions").

    Attributes:
      hypotheses: M, the candidate maps built at the coarse level (the lowest-L sign patterns; min(M, 2^k) of them).
      survivors: at most this many hypotheses reach the dense level and the final choice.
      refine_rounds: rounds of vertex-level refinement of each survivor's fine matches (0: none), each with fresh
        Dijkstra rows from the moved images.
      fine_factor: the fine level's radius, a fraction of r (r / 2).
      min_fine_bases: the fewest bases the fine sampling accepts.
      min_orientation: fine-level orientation agreement below which a hypothesis is a mirror and is dropped.
      same_factor: two hypotheses whose fine images lie within this many fine radii (r / 2) of each other on average
        are one.
      refine_scale: anchor weights exp(-d / (refine_scale r)) of the vertex refinement.
      refine_candidates: target vertices (geodesically nearest the current image) the refinement tries per image.
      trilateration_k: landmarks per vertex in the trilateration; trilateration_eps: its weights' offset (r).
      candidate_factor: trilateration candidates: the target vertices within about this many fine radii.
      n_eigenpairs: Laplace-Beltrami eigenpairs of each shape.
      zoomout: ZoomOut's schedule (k_init, k_final, step). The default carries the map to 120 eigenfunctions in
        steps of 10 (before: 80 in steps of 5; docs/results.md section 0, "ZoomOut to 120 eigenfunctions").
      choice_eigenpairs: the eigenpairs the choice's evidence reads (the WKS, the functional maps' commutativity):
        80, the spectra its weights were fitted with, whatever ZoomOut's schedule reads (at most ``zoomout``'s
        k_final and ``n_eigenpairs``: `evidence_k`).
      zoomout_neighbors: target vertices (nearest in 3D) searched around each current image (scaled by n_target /
        n_source as the other target counts are; with ``zoomout_reference``, also grown with a fine source:
        `zoomout_neighbor_count`).
      zoomout_reference: None (the default), or a source resolution ``zoomout_neighbors`` is given at: a source finer
        than it searches n_source / zoomout_reference times as many target vertices, so that the neighbourhoods
        cover the same part of the surface as at that resolution. Tried at 5000 (docs/results.md section 0,
        "ZoomOut's neighbourhoods on finer meshes"): the dense error of the 16K-28K datasets fell (jump 0.0263 ->
        0.0231, TOSCA high-resolution 0.0258 -> 0.0204), but one run of the 144 was confused (by a margin of 0.013),
        so it is not the default.
      winner_reference: a source resolution (default 5000, where ``zoomout_neighbors`` was given), or None: after
        the choice (made on the maps of the usual neighbourhoods), a source finer than this has the winner's
        trilaterated map finished by ZoomOut once more in neighbourhoods grown as ``zoomout_reference`` would grow
        them (`winner_neighbor_count`; 408 on a 16K mesh). The choice and every other map are unchanged; only the
        winner's dense map is finer: over the 144 runs of docs/results.md section 0 dense error 0.0219 -> 0.0207
        (jump 0.0263 -> 0.0234, TOSCA high-resolution 0.0258 -> 0.0205; vlasic_samba 0.0188 -> 0.0195), a 16K pair
        about 1.14x the time ("The winner finished in wider neighbourhoods" there).
      winner_neighbors: the winner's second ZoomOut searches at least this many target vertices around each image
        (at the source's resolution, scaled by n_target / n_source as ``zoomout_neighbors`` is), so that more than
        ``zoomout_neighbors`` finishes the winner again on any mesh. Default 128: only meshes finer than
        ``winner_reference`` are finished again. 256 (chosen on FAUST across its two subjects, runs outside the 144 of
        docs/results.md section 0: on the 31 right picks of 34 runs the dense error was 0.0276 with 128, 0.0257 with
        256, 0.0347 with 512) lowers the 144 runs' dense error from 0.0207 to 0.0203 (FAUST 0.0198 -> 0.0184, TOSCA
        5K 0.0256 -> 0.0237) at 1.22x the time of a 5K pair: an option, not the default, while speed is short of its
        targets ("The winner's second ZoomOut on 5K meshes" there).
      zoomout_subsample: source vertices searched during ZoomOut's iterations (every vertex at the end).
      zoomout_spread: ZoomOut's final search starts each vertex outside that subsample from the image its
        geodesically nearest subsampled vertex reached in the iterations (one multi-source Dijkstra a pair), not
        from the vertex's own trilaterated image; False: from its own, as before this option. Over the 144 runs of
        docs/results.md section 0 dense error 0.0207 -> 0.0192, within 0.05 91.8% -> 92.9%, 0 confused both
        ("ZoomOut's final search from the subsample's images" there).
      spectral_k: eigenfunctions of the spectral-residual evidence.
      rigidity_radius: neighbourhood radius of the local-rigidity evidence (r); probes: vertices it is measured at.
      wks_energies: energies of the wave kernel signature evidence.
      weights: `ChoiceWeights`, the evidence's weights in the choice.
      cloud_weights: the same for a pair of point clouds: the defaults plus the mean curvature's disagreement,
        1 x its mean and 4 x its median (a cloud's spectra come from a graph that takes short cuts where parts touch;
        its curvature is fitted to each point's neighbours). Chosen leave one dataset out on the 48 cloud runs of
        docs/results.md section 7 (FAUST's and TOSCA's), both folds picking 4 x the median.
      cloud_survivors, cloud_survivor_ratio: a pair of point clouds (a mesh paired with a cloud included) lets up to
        ``cloud_survivors`` hypotheses reach the dense level: the ``survivors`` of a mesh pair and the next ones whose
        fine D_iso is within ``cloud_survivor_ratio`` x the best's (None: any). A cloud's graph geodesics take short
        cuts where parts touch, so the right hypothesis is ranked lower among near-equal ones more often than on a
        mesh. The ratio was chosen on the 48 cloud runs of docs/results.md section 7 over 1.0 (none), 1.05, 1.1, 1.15,
        1.2 and None: FAUST's runs pick 1.1, TOSCA's 1.15 (1.1-None within 0.0001 of each other); both together 1.1.
      ambiguity_threshold: a pick whose `isojax.tracked.choice.ambiguity` reaches this is flagged ``ambiguous``
        (a warning line from the CLI). Chosen again, by the same rule, when ZoomOut's final search began to start
        from the subsample's images (`zoomout_spread`: every map's curvature disagreement fell, the right ones' most;
        with 1.12 the flag caught 4 of 9 wrong picks where it had caught 5 of 8): a round number below the wrong
        picks' 10th percentile (1.067) on 100 cross-subject FAUST runs (FAUST subject 0 against subject 1, seed 0,
        the honest protocol; `benchmarks/choice_records.py --faust-cross --seeds 0 --tracked '{}'`): 1.06 flags 9 of
        their 9 wrong picks and 7 of their 91 right ones (7.7%); held out, none of the 144 runs of docs/results.md
        section 0 (all right) and, of the 16 harder runs of seed 0, the one wrong pick and 1 of the 15 right ones (as
        1.12 did). Before: 1.12, chosen the same way on 300 cross-subject runs of the earlier maps.
      ambiguity_repick: on an ambiguous pick, take a second look: every survivor finished by ZoomOut, and the one
        whose map has the lowest median curvature disagreement wins (the flag stays set). An option, off: replayed on
        the 300 cross-subject records it took 30 wrong picks to 24, but run afresh on 100 of those runs (seed 0, with
        today's maps) it put 1 right and made 3 right picks wrong (8 -> 10); on the 48 hard runs 1 -> 0
        (docs/results.md section 0, "The ambiguity flag").
      zoomout_top: how many survivors ZoomOut finishes before the final choice: the best this many by the same
        evidence measured on their trilaterated maps (a ZoomOut costs more than everything else a survivor needs).
        At least ``survivors`` (the default): every survivor is finished and the choice weighs every finished map;
        1: the choice on the trilaterated maps stands. Fewer is faster and flips more often on hard pairs: on 300
        cross-subject FAUST runs 3 confused 56 and 2 confused 74 where finishing all confused 52, with the choice's
        weights before the median terms (the 144 runs of docs/results.md section 0 read the same for 4, 3 and 2;
        "Which survivors ZoomOut finishes" there).
      zoomout_gap: of those, ZoomOut finishes only the survivors whose choice score on their trilaterated map is
        within this of the best survivor's (None: the best ``zoomout_top``, whatever their scores). A survivor whose
        trilaterated map is far behind is rarely the right pick once it is finished: the default 1.0 was chosen with
        the weights, leave one group out on the 492 recorded runs of docs/results.md section 0 ("The choice's
        weights"; 1.0 in 7 of the 10 folds); it finishes 2.4 of the 3.9 survivors of the 144 runs there.
      zoomout_all: finish every survivor by ZoomOut even so: `survivor_maps` then holds every survivor's finished
        map (the runner-up's included) and the choice report the evidence of those maps (``zoomout_terms``). Else a
        survivor that was not finished keeps its trilaterated map.
      exact_isometry: detect an exact isometry (a shape against a relabelled, moved copy of itself) and snap the
        map to it (`MatchResult.tracked.exact_isometry` says whether it fired); a pair that is not one is unchanged.
      exact_tol: two normalised distances agree exactly within this (float32 rounding of equal Dijkstra rows).
    """

    hypotheses: int = 16
    survivors: int = 4
    refine_rounds: int = 2
    fine_factor: float = 0.5
    min_fine_bases: int = 7
    min_orientation: float = 0.5
    same_factor: float = 0.25
    refine_scale: float = 1.5
    refine_candidates: int = 512
    trilateration_k: int = 12
    trilateration_eps: float = 0.2
    candidate_factor: float = 1.5
    n_eigenpairs: int = 120
    zoomout: tuple[int, int, int] = (10, 120, 10)
    choice_eigenpairs: int = 80
    zoomout_neighbors: int = 128
    zoomout_reference: int | None = None
    winner_reference: int | None = 5000
    winner_neighbors: int = 128
    zoomout_subsample: int = 2000
    zoomout_spread: bool = True
    spectral_k: int = 40
    rigidity_radius: float = 1.0
    probes: int = 2000
    wks_energies: int = 32
    weights: ChoiceWeights = ChoiceWeights()
    cloud_weights: ChoiceWeights = ChoiceWeights(curvature=1.0, curvature_median=4.0)
    cloud_survivors: int = 8
    cloud_survivor_ratio: float | None = 1.1
    ambiguity_threshold: float = 1.06
    ambiguity_repick: bool = False
    zoomout_top: int = 4
    zoomout_gap: float | None = 1.0
    zoomout_all: bool = False
    exact_isometry: bool = True
    exact_tol: float = 1e-5

    def __post_init__(self):
        missing = [f.name for f in dataclasses.fields(self) if f.name not in _TRACKED_RULES]
        if missing:
            raise TypeError(f"TrackedOptions fields without a rule in isojax.config._TRACKED_RULES: {missing}")
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _TRACKED_RULES[f.name](f"tracked.{f.name}", getattr(self, f.name)))
        k_init, k_final, _ = self.zoomout
        if k_final > self.n_eigenpairs or self.spectral_k > self.n_eigenpairs:
            raise ConfigError(f"tracked.zoomout={self.zoomout}, spectral_k={self.spectral_k}: need at most "
                              f"n_eigenpairs={self.n_eigenpairs} eigenfunctions; raise n_eigenpairs or lower them")

    @property
    def evidence_k(self) -> int:
        """The eigenpairs the choice's evidence reads: ``choice_eigenpairs``, at most ZoomOut's k_final."""
        return min(self.choice_eigenpairs, self.zoomout[1])

    def replace(self, **changes) -> TrackedOptions:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def zoomout_neighbor_count(self, n_target: int, n_source: int) -> int:
        """ZoomOut's target neighbourhood size for a pair: ``zoomout_neighbors`` times n_target / n_source
        (`target_count`); with a ``zoomout_reference``, times n_target / min(n_source, zoomout_reference) instead
        (a finer source's neighbourhoods grow with it). At most ``n_target``."""
        return self._neighbor_count(self.zoomout_reference, n_target, n_source)

    def winner_neighbor_count(self, n_target: int, n_source: int) -> int:
        """The neighbourhood size the winner is finished with (``winner_reference``): at least
        `zoomout_neighbor_count` (the same where the winner needs no second ZoomOut)."""
        return max(self._neighbor_count(self.winner_reference, n_target, n_source),
                   self.target_count(self.winner_neighbors, n_target, n_source),
                   self.zoomout_neighbor_count(n_target, n_source))

    def _neighbor_count(self, reference: int | None, n_target: int, n_source: int) -> int:
        ref = n_source if reference is None else min(n_source, reference)
        return self.target_count(self.zoomout_neighbors, n_target, ref)

    @staticmethod
    def target_count(count: int, n_target: int, n_source: int, *, step: int = 8) -> int:
        """A count of target vertices given at the source's resolution (``refine_candidates``,
        ``zoomout_neighbors``), scaled by ``n_target / n_source`` and rounded to a multiple of ``step`` (pairs of
        similar sizes share compiled kernels; a same-resolution pair keeps the count), at most ``n_target``."""
        scaled = count * n_target / max(n_source, 1)
        return int(min(max(step, step * round(scaled / step)), n_target))


_TRACKED_RULES = {
    "hypotheses": _int(1, why="how many candidate maps the tracked method builds (default 16, at most 2^k)"),
    "survivors": _int(1, why="how many hypotheses reach the dense level (default 4)"),
    "refine_rounds": _int(0, 10, why="rounds of vertex-level refinement (default 2; 0: none)"),
    "fine_factor": _real(0.0, 1.0, lo_open=True, hi_open=True, why="the fine radius as a fraction of r (default 0.5)"),
    "min_fine_bases": _int(3, why="the fewest fine bases (default 7)"),
    "min_orientation": _real(0.0, 1.0, why="an orientation agreement (default 0.5)"),
    "same_factor": _real(0.0, why="a distance in units of the fine radius (default 0.25)"),
    "refine_scale": _real(0.0, lo_open=True, why="a distance in units of r (default 1.5)"),
    "refine_candidates": _int(1, why="target vertices tried per image (default 512)"),
    "trilateration_k": _int(1, why="landmarks per vertex (default 12)"),
    "trilateration_eps": _real(0.0, lo_open=True, why="a distance in units of r (default 0.2)"),
    "candidate_factor": _real(0.0, lo_open=True, why="a multiple of the fine radius (default 1.5)"),
    "n_eigenpairs": _int(2, why="Laplace-Beltrami eigenpairs (default 120)"),
    "choice_eigenpairs": _int(2, why="eigenpairs the choice's evidence reads (default 80)"),
    "zoomout": _schedule,
    "zoomout_neighbors": _int(1, why="target vertices searched per image (default 128)"),
    "zoomout_reference": _int(1, optional=True, why="a source resolution in vertices, or None (the default)"),
    "winner_reference": _int(1, optional=True, why="a source resolution in vertices, or None"),
    "winner_neighbors": _int(1, why="target vertices searched per image in the winner's second ZoomOut"),
    "zoomout_subsample": _int(1, why="source vertices searched during ZoomOut's iterations (default 2000)"),
    "spectral_k": _int(1, why="eigenfunctions of the spectral residual (default 40)"),
    "rigidity_radius": _real(0.0, lo_open=True, why="a distance in units of r (default 1)"),
    "probes": _int(1, why="vertices the rigidity is measured at (default 2000)"),
    "wks_energies": _int(2, why="energies of the wave kernel signature (default 32)"),
    "weights": _nested(ChoiceWeights, "ChoiceWeights(spectral_residual=1.0, ...) or a dict of weights"),
    "cloud_weights": _nested(ChoiceWeights, "ChoiceWeights(curvature_median=4.0, ...) or a dict of weights"),
    "cloud_survivors": _int(1, why="how many hypotheses of a pair of point clouds reach the dense level (default 8)"),
    "cloud_survivor_ratio": _real(1.0, optional=True, why="a ratio of fine D_iso (default 1.1; None: any)"),
    "ambiguity_threshold": _real(0.0, why="a ratio of curvature disagreements (default 1.06)"),
    "ambiguity_repick": _flag,
    "zoomout_top": _int(1, why="survivors finished by ZoomOut before the final choice (default 4: all)"),
    "zoomout_gap": _real(0.0, optional=True, why="a difference of choice scores (default 1.0; None: no gap)"),
    "zoomout_all": _flag,
    "zoomout_spread": _flag,
    "exact_isometry": _flag,
    "exact_tol": _real(0.0, why="a normalised distance (default 1e-5)"),
}


#: Fields that only the paper's method reads; a tracked config refuses a non-default value for them.
_PAPER_ONLY = {"flips": "paper", "flip_candidates": 4, "soft": "off", "assignment_cost": "l2"}


@dataclasses.dataclass(frozen=True)
class MatchConfig:
    """Options of `isojax.match`.

    The default ``method="tracked"`` (`isojax.tracked`) goes beyond the paper: the paper's stages produce
    ``hypotheses`` candidate maps (the lowest-L sign patterns), tracked to a finer level, pruned by orientation, each
    refined to vertices and extended to a dense map, and the choice among them is made there; every source vertex
    gets an image (`MatchResult.dense_map`). `MatchConfig.paper()` (``method="paper"``) is the paper's method
    exactly (Sec. 3-5, K = 6, r = 0.1, L2 cost, sequential greedy), with the next base drawn at random among the
    unmarked vertices (seeded): the paper picks it "arbitrarily"; ``sampling="lowest"`` is its reproducible reading
    that depends on the vertex order.

    Attributes:
      method: ``"tracked"`` (the default) or ``"paper"``. ``flips``, ``flip_candidates``, ``soft`` and
        ``assignment_cost`` are options of the paper's method only, ``tracked`` of the
        tracked method only.
      tracked: `TrackedOptions`, the tracked method's own knobs (hypotheses, survivors, refinement, ZoomOut, the
        choice's weights, the exact-isometry snap).
      radius: patch radius r as a fraction of the shape's maximum geodesic distance (Sec. 3; the paper: about 0.1,
        giving about 50 bases on a human). Ignored when ``n_bases`` is set.
      n_bases: alternative to ``radius``: search the radius that gives about this many bases on the source; the
        target is then sampled with the same radius, as the paper does.
      sampling: rule for the next base among the unmarked vertices: ``"random"`` (seeded, the default), ``"lowest"``
        (lowest vertex index: the paper's reproducible protocol) or ``"fps"`` (farthest from the bases chosen so far).
      seed: the seed of every random draw (`Seeds`: the target's sampling uses ``seed + 1`` so both shapes are
        sampled independently).
      k: dimension K of the spectral domain (Sec. 4; the paper: 6). 2^K sign patterns are searched.
      sigma: width of the Gaussian geodesic affinity exp(-d^2 / (2 sigma^2)) on normalised distances (the paper: 1).
      assignment_cost: the initial matching's edge weights: ``"l2"`` (the paper's L2 in the spectral domain) or
        ``"l2+curvature"`` (w1 L2 + w2 kappa, Sec. 7). (D_iso, the isometry cost the greedy minimises, is not an
        option.)
      curvature_weights: (w1, w2) for ``"l2+curvature"`` (the paper: 0.5, 0.5).
      assignment_solver: ``"scipy"`` (`scipy.optimize.linear_sum_assignment`, one candidate at a time) or ``"jax"``
        (optax's jit-able Hungarian, vmapped over the candidates), for both methods; both give a minimum-cost
        matching (they may differ where two matchings cost the same to float32 rounding).
      greedy: ``"sequential"`` (the paper's traversal), ``"batched"`` (all proposals at once, a conflict-free subset
        accepted per round) or ``"off"``.
      moves: ``"paper"``: exactly the pseudocode of Sec. 5.2 (s_i takes t_c if that lowers v_iso, then s_i^+ takes
        t_j if that lowers its v_iso; if the second test fails, two sources share t_c). ``"swap"``: the same
        candidate, but s_i and s_i^+ exchange targets only if the exchange as a whole lowers D_iso, so the map stays
        injective.
      flips: ``"paper"``: the sign pattern with the lowest L is used (Sec. 4). ``"orientation"``: the
        ``flip_candidates`` lowest-L patterns are each taken through assignment and greedy, and the first (lowest L)
        whose map keeps the surface's orientation is kept: a left/right mirror flip reverses it.
      flip_candidates: how many sign patterns ``"orientation"`` tries.
      soft: the differentiable soft-isometry solver (`isojax.soft`) in the pipeline: ``"off"`` (the paper),
        ``"initial"`` (each candidate's initial map is `isojax.soft.soft_match` started from its spectral cost,
        instead of the Hungarian; the greedy follows) or ``"refine"`` (after the greedy, each candidate's map is
        refined by `isojax.soft.soft_refine` and polished by the greedy again; the better of the two maps by D_iso
        is kept, so the refiner never makes a map worse).
      neighbor_factor: base neighbors eta(b) are the other bases within ``neighbor_factor * r`` (2: patches touch);
        see `neighbor_cutoff`.
      max_neighbors: at most this many nearest neighbors per base are kept (a static array size).
      max_ties: at most this many most-voted candidates are compared by v_iso when votes tie.
      max_sweeps: cap on greedy sweeps (rounds in batched mode). The paper never needed more than 7.
      tol: a move is accepted only if it lowers v_iso by more than this (normalised distance units).
      sign_chunk: sign patterns scored at once; bounds the memory of the sign-flip search (chunk x n x m floats).
      strict: refuse a mesh with any defect (non-manifold edges or vertices, unreferenced or duplicate vertices,
        degenerate faces, inconsistent winding, several components) instead of repairing it with a warning
        (`isojax.load_mesh`); isojax's behaviour before 0.3.
      largest_component: with ``strict``, keep the largest connected component instead of refusing the mesh (the
        default repair does so anyway).
      allow_nonmanifold: with ``strict``, proceed (with a warning) on meshes with non-manifold edges (the default
        repair drops the faces that make them so).
    """

    method: Method = "tracked"
    tracked: TrackedOptions = TrackedOptions()
    radius: float = 0.1
    n_bases: int | None = None
    sampling: Sampling = "random"
    seed: int = 0
    k: int = 6
    sigma: float = 1.0
    assignment_cost: AssignmentCost = "l2"
    curvature_weights: tuple[float, float] = (0.5, 0.5)
    assignment_solver: AssignmentSolver = "scipy"
    greedy: Greedy = "sequential"
    moves: Moves = "paper"
    flips: Flips = "paper"
    flip_candidates: int = 4
    soft: Soft = "off"
    neighbor_factor: float = 2.0
    max_neighbors: int = 24
    max_ties: int = 8
    max_sweeps: int = 20
    tol: float = 1e-7
    sign_chunk: int = 8
    strict: bool = False
    largest_component: bool = False
    allow_nonmanifold: bool = False

    def __post_init__(self):
        # Every field is checked against its rule in _RULES (its type, finiteness and range) and stored normalised (a
        # Python float, int, bool, str or tuple), so a bad value fails here, in one line, not deep in a stage.
        missing = [f.name for f in dataclasses.fields(self) if f.name not in _RULES]
        if missing:
            raise TypeError(f"MatchConfig fields without a validation rule in isojax.config._RULES: {missing}")
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _RULES[f.name](f.name, getattr(self, f.name)))
        if self.flip_candidates > 2**self.k:
            raise ConfigError(f"flip_candidates={self.flip_candidates}: must be at most 2^k = {2**self.k} "
                              f"(k={self.k}); there are only 2^k sign patterns to try")
        if self.method == "tracked":
            for name, default in _PAPER_ONLY.items():
                if getattr(self, name) != default:
                    raise ConfigError(f"{name}={getattr(self, name)!r} is an option of the paper's method; use "
                                      f"MatchConfig.paper({name}={getattr(self, name)!r}) (CLI: --preset paper), or "
                                      "leave it out: the tracked method resolves flips by its own hypotheses")
        elif self.tracked != TrackedOptions():
            raise ConfigError("tracked=TrackedOptions(...): options of the tracked method, which MatchConfig.paper() "
                              "does not run; leave them out, or drop method='paper'")

    def load_options(self) -> dict:
        """The keyword arguments of `isojax.load_mesh` this config asks for (``strict``, ``largest_component``,
        ``allow_nonmanifold``)."""
        return dict(strict=self.strict, largest_component=self.largest_component,
                    allow_nonmanifold=self.allow_nonmanifold)

    def replace(self, **changes) -> MatchConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @property
    def seeds(self) -> Seeds:
        """Every seed the match uses (`Seeds`), from ``seed``."""
        return Seeds.from_seed(self.seed)

    def spectral_options(self, n_candidates: int | None = None) -> SpectralOptions:
        """The static options of the spectral stage: M = ``n_candidates`` patterns kept (default `n_candidates`)."""
        return SpectralOptions(k=self.k, sigma=self.sigma, n_candidates=self.n_candidates if n_candidates is None
                               else int(n_candidates), chunk=self.sign_chunk, weights=self.curvature_weights)

    def greedy_options(self) -> GreedyOptions:
        """The options of the greedy stage besides its cutoff (`neighbor_cutoff`)."""
        return GreedyOptions(tol=self.tol, mode=self.greedy, moves=self.moves, max_sweeps=self.max_sweeps,
                             max_neighbors=self.max_neighbors, max_ties=self.max_ties)

    @property
    def n_hypotheses(self) -> int:
        """M of the tracked method: ``tracked.hypotheses``, at most the 2^k sign patterns there are."""
        return min(self.tracked.hypotheses, 2**self.k)

    @property
    def n_candidates(self) -> int:
        """M, how many sign patterns are taken through assignment and greedy: 1 for the paper's flips."""
        return 1 if self.flips == "paper" else min(self.flip_candidates, 2**self.k)

    def neighbor_cutoff(self, radius: float) -> float:
        """The base-neighbor radius for patch radius ``radius``: ``neighbor_factor * radius`` (normalised)."""
        return float(self.neighbor_factor) * float(radius)

    @classmethod
    def paper(cls, **changes) -> MatchConfig:
        """The paper's method exactly (Sec. 3-5), with optional changes (e.g. ``radius=0.05``)."""
        return cls(**{"method": "paper", **changes})

    def to_dict(self) -> dict:
        """Every option as plain JSON values (what a report's ``config`` holds: tuples as lists); `from_dict` reads it
        back."""
        return _plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, d: dict) -> MatchConfig:
        """The `MatchConfig` of a report's ``config`` (`to_dict`), validated like any other."""
        return cls(**d)


def _plain(x):
    """``x`` with every tuple a list, recursively (what JSON gives back)."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


_RULES = {
    "method": _choice(Method),
    "tracked": _nested(TrackedOptions, "TrackedOptions(survivors=4, ...) or a dict of its options"),
    "radius": _real(0.0, 1.0, lo_open=True, hi_open=True,
                    why="a fraction of the maximum geodesic distance (the paper uses about 0.1)"),
    "n_bases": _int(3, optional=True, why="the number of bases to aim for (the paper uses about 50)"),
    "sampling": _choice(Sampling),
    "seed": _int(0, why="a non-negative seed of the random sampling (the target uses seed + 1)"),
    "k": _int(2, 12, why="the dimension K of the spectral embedding (the paper uses 6): K = 1 keeps only the first "
              "eigenvector, which has one sign on every shape, and 2^K sign patterns are searched"),
    "sigma": _real(0.01, 10.0, why="the width of the Gaussian affinity on distances normalised to [0, 1] (the paper "
                   "uses 1); a narrower one makes every affinity between bases underflow to 0, a wider one makes them "
                   "all equal"),
    "assignment_cost": _choice(AssignmentCost),
    "curvature_weights": _weights,
    "assignment_solver": _choice(AssignmentSolver),
    "greedy": _choice(Greedy),
    "moves": _choice(Moves),
    "flips": _choice(Flips),
    "flip_candidates": _int(1, why="how many sign patterns flips='orientation' tries (at most 2^k)"),
    "soft": _choice(Soft),
    "neighbor_factor": _real(1.0, lo_open=True, why="bases are at least r apart, so a factor of 1 or less leaves "
                             "every base without neighbors (2: patches touch)"),
    "max_neighbors": _int(1, why="a static array size (default 24)"),
    "max_ties": _int(1, why="how many tied candidates are compared (default 8)"),
    "max_sweeps": _int(1, 10_000, why="the greedy's sweep cap; its trace holds max_sweeps + 1 values (the paper never "
                       "needed more than 7)"),
    "tol": _real(0.0, why="the least v_iso gain a greedy move needs (default 1e-7)"),
    "sign_chunk": _int(1, why="how many sign patterns are scored at once (default 8)"),
    "strict": _flag,
    "largest_component": _flag,
    "allow_nonmanifold": _flag,
}
