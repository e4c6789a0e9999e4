"""The result of `isojax.match`, its JSON report, and the one place where distances become units of r.

A `MatchResult` has one core that means the same for both methods (the bases of each shape, the target vertex each
source base maps to, its D_iso, v_iso* and orientation, the dense map when there is one, the scores against a ground
truth, timings and the config), and each method's own diagnostics beside it: `PaperDetails` (the paper's trace, sign
patterns and candidates) or `TrackedDetails` (the hypotheses, the choice among them, the survivors' maps). No field
is ever filled with a placeholder.

`MatchResult` keeps every distance normalised (a fraction of the shape's maximum geodesic distance) beside the patch
radius r. Reports (``isojax match -o OUT.json``, ``isojax evaluate``'s pairs.jsonl) give distances in units of r, as
the paper's Table 1 does, through `in_units_of_r`; `load_result` reads a report back, and a report read back and
written again is the same file.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np

from .config import MatchConfig
from .errors import IsojaxError

__all__ = ["MatchResult", "PaperDetails", "TrackedDetails", "DISTANCE_KEYS", "in_units_of_r", "load_result"]

#: Keys whose values are distances (normalised in Python, units of r in reports), with or without ``_initial``.
DISTANCE_KEYS = frozenset({"d_iso", "v_iso_max", "d_iso_trace", "d_ground", "v_ground_max", "d_ground_floor",
                           "d_ground_sym", "d_ground_symaware", "gt_extension_max", "d_iso_coarse",
                           "d_iso_fine"})

_UNITS = "distances in units of the patch radius r; r is a fraction of the shape's maximum geodesic distance"
#: Keys whose dicts hold no distances (options and seconds), left alone by the unit conversion.
_NOT_SCALED = ("config", "timings", "repairs")


def _is_distance(key: str) -> bool:
    return key.removesuffix("_initial") in DISTANCE_KEYS


def _scale(d: dict, factor: float) -> dict:
    """A copy of dict ``d`` with every distance entry multiplied by ``factor`` (in nested dicts and lists of dicts)."""
    out = {}
    for k, v in d.items():
        if k in _NOT_SCALED:
            out[k] = v
        elif isinstance(v, dict):
            out[k] = _scale(v, factor)
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            out[k] = [_scale(x, factor) for x in v]
        elif _is_distance(k) and v is not None:
            out[k] = (np.asarray(v, dtype=np.float64) * factor).tolist() if isinstance(v, (list, np.ndarray)) \
                else float(v) * factor
        else:
            out[k] = v
    return out


def in_units_of_r(d: dict, radius: float, read: dict | None = None) -> dict:
    """A copy of ``d`` with every distance (keys in `DISTANCE_KEYS`, with or without ``_initial``, also in nested
    dicts and lists of dicts) divided by the patch radius: normalised distances -> units of r.

    ``read``: the report ``d`` was read from (`load_result`), if any. Dividing a value read as ``y`` and stored as
    ``y * r`` by r does not always give ``y`` back in floating point; so a value that is still exactly ``y * r`` is
    written as the ``y`` it was read as, and a report read back and written again is the same file, digit for digit.
    """
    r = float(radius)
    out = {}
    for k, v in d.items():
        was = read.get(k) if isinstance(read, dict) else None
        if k in _NOT_SCALED:
            out[k] = v
        elif isinstance(v, dict):
            out[k] = in_units_of_r(v, r, was)
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            was = was if isinstance(was, list) and len(was) == len(v) else [None] * len(v)
            out[k] = [in_units_of_r(x, r, w) for x, w in zip(v, was, strict=True)]
        elif _is_distance(k) and v is not None:
            out[k] = _units(v, r, was)
        else:
            out[k] = v
    return out


def _units(v, r: float, was):
    """A normalised distance (or array of them) in units of r; where ``was * r`` equals it exactly, ``was``."""
    if isinstance(v, (list, tuple, np.ndarray)):
        a = np.asarray(v, dtype=np.float64)
        new = a / r
        if was is not None:
            try:
                w = np.asarray(was, dtype=np.float64)
            except (TypeError, ValueError):
                w = None
            if w is not None and w.shape == a.shape:
                new = np.where(w * r == a, w, new)
        return new.tolist()
    x = float(v)
    if isinstance(was, (int, float)) and not isinstance(was, bool) and float(was) * r == x:
        return float(was)
    return x / r


def _lists(d: dict) -> dict:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}


@dataclasses.dataclass(frozen=True, eq=False)
class PaperDetails:
    """What the paper's method (`MatchConfig.paper()`) found on its way, besides the core of `MatchResult`.

    Attributes:
      perm: ``[n]`` matched target base (an index into ``base_idx_tgt``) of each source base after greedy, -1 if none.
      perm_initial: ``[n]`` the same for the initial (spectral + Hungarian) matching.
      d_iso_initial, v_iso_max_initial: D_iso and v_iso* (Eq. 1-2) of the initial matching.
      orientation_initial: the initial matching's orientation agreement.
      d_iso_trace: ``[n_sweeps + 1]`` D_iso before the greedy and after each sweep.
      n_sweeps: greedy sweeps run; converged: whether the last sweep changed nothing.
      signs: ``[k]`` the chosen sign pattern; sign_scores: ``[2^k]`` L for every pattern (Sec. 4).
      candidates: one dict per sign pattern taken through assignment and greedy (one, unless
        ``config.flips == "orientation"``), in increasing L: pattern, signs, sign_score (L), d_iso_initial, d_iso,
        orientation_initial, orientation.
      chosen: index of the chosen candidate.
    """

    perm: np.ndarray
    perm_initial: np.ndarray
    d_iso_initial: float
    v_iso_max_initial: float
    orientation_initial: float
    d_iso_trace: np.ndarray
    n_sweeps: int
    converged: bool
    signs: np.ndarray
    sign_scores: np.ndarray
    candidates: list
    chosen: int

    @property
    def n_shared_targets(self) -> int:
        """Target bases matched to two or more source bases (the paper's moves allow it; ``moves="swap"`` does not)."""
        return int((np.bincount(self.perm[self.perm >= 0]) > 1).sum())

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["signs"] = self.signs.astype(int)
        d["n_shared_targets"] = self.n_shared_targets
        return _lists(d)

    @classmethod
    def from_dict(cls, d: dict) -> PaperDetails:
        arr = np.asarray
        return cls(perm=arr(d["perm"], np.int64), perm_initial=arr(d["perm_initial"], np.int64),
                   d_iso_initial=_nan(d["d_iso_initial"]), v_iso_max_initial=_nan(d["v_iso_max_initial"]),
                   orientation_initial=_nan(d["orientation_initial"]),
                   d_iso_trace=arr(d["d_iso_trace"], np.float64), n_sweeps=int(d["n_sweeps"]),
                   converged=bool(d["converged"]), signs=arr(d["signs"], np.float32),
                   sign_scores=arr(d["sign_scores"], np.float64), candidates=d["candidates"], chosen=int(d["chosen"]))


@dataclasses.dataclass(frozen=True, eq=False)
class TrackedDetails:
    """What the tracked method (the default) found on its way, besides the core of `MatchResult`.

    Attributes:
      hypotheses: one dict per hypothesis, in increasing L: its sign ``pattern``, ``signs``, ``sign_score`` L,
        ``d_iso_coarse`` and ``d_iso_fine`` (base to base at r and r / 2), ``orientation_fine``, whether it
        ``survived`` the pruning, and its ``choice_score`` (None if it did not reach the choice).
      choice: the choice among the survivors (`isojax.tracked.choice.ChoiceReport.to_dict`): ``winner`` and
        ``runner_up`` (hypothesis indices, -1 if alone), ``margin``, ``scores``, ``terms``, ``survivors``.
      sign_scores: ``[2^k]`` L for every sign pattern at the coarse level (Sec. 4).
      exact_isometry: whether the pair was found to be an exact isometry (a relabelled copy) and the map snapped to
        it (``config.tracked.exact_isometry``); False on any other pair.
      survivor_maps: ``{hypothesis: [nv_src] dense map}`` of every survivor before the winner's exact-isometry snap,
        input files' vertex order: the contenders' finished by ZoomOut (what the final choice weighed), the others'
        trilaterated (``TrackedOptions(zoomout_all=True)``: all finished); not written to the report (None when read
        back).
    """

    hypotheses: list
    choice: dict
    sign_scores: np.ndarray
    exact_isometry: bool
    survivor_maps: dict | None = dataclasses.field(default=None, repr=False)

    @property
    def winner(self) -> int:
        return int(self.choice["winner"])

    def to_dict(self) -> dict:
        return _lists({"hypotheses": self.hypotheses, "choice": self.choice, "sign_scores": self.sign_scores,
                       "exact_isometry": self.exact_isometry})

    @classmethod
    def from_dict(cls, d: dict) -> TrackedDetails:
        return cls(hypotheses=d["hypotheses"], choice=d["choice"], sign_scores=np.asarray(d["sign_scores"], np.float64),
                   exact_isometry=bool(d["exact_isometry"]))


@dataclasses.dataclass(frozen=True, eq=False)
class MatchResult:
    """A correspondence between two shapes and its measures. Every distance is normalised (a fraction of the shape's
    maximum geodesic distance); divide by ``radius`` for units of r, or use `to_dict`.

    Every field has one meaning for both methods; what only one method has is in ``paper`` or ``tracked``.

    Attributes:
      base_idx_src, base_idx_tgt: ``[n]``, ``[m]`` the base vertices sampled on each shape (at the coarse radius r),
        indices in each input file's own vertex order.
      images: ``[n]`` the target vertex each source base maps to (-1: unmatched), input file's order. The paper's
        method maps bases to bases (``images = base_idx_tgt[paper.perm]``); the tracked method maps them to vertices.
      radius: the patch radius r.
      d_iso, v_iso_max: D_iso and v_iso* (Eq. 1-2) of the map from the source bases to their images.
      orientation: fraction of neighboring source-base triples whose orientation the map keeps (near 0: a
        whole-body left/right mirror flip).
      dense_map: ``[nv_src]`` target vertex of every source vertex, both in the input files' vertex order (-1 for a
        vertex the loader left out: unreferenced, or on a smaller component); None for the paper's method, which
        maps bases only.
      ground_truth: None, or the scores of the map against ground truth (`isojax.eval.scoring.score_result`).
      timings: seconds per stage (``compile``: JIT compilation, counted apart from the stages).
      config: the `MatchConfig` used: matching again with it gives the same map.
      D_src, D_tgt: ``[n, n]``, ``[m, m]`` distances between the bases of each shape (float64); None when read back.
      paper: `PaperDetails` for the paper's method, else None.
      tracked: `TrackedDetails` for the tracked method, else None.
      repairs: what the loader repaired in each input (`isojax.load_mesh`): one dict per repair with ``mesh``
        (``"source"`` or ``"target"``), ``file``, ``kind``, ``count``, ``found`` and ``action``, the same as the
        warnings; an empty list when both inputs were clean, None for a report written before 0.3.
      labels: what the report names the inputs by (``source``, ``target``, the demo's ``description``), or None.
      report: the report this result was read from (`load_result`), else None: `to_dict` writes an unchanged
        distance as it was read, so a report read back and written again is the same file.
    """

    base_idx_src: np.ndarray
    base_idx_tgt: np.ndarray
    images: np.ndarray
    radius: float
    d_iso: float
    v_iso_max: float
    orientation: float
    dense_map: np.ndarray | None
    ground_truth: dict | None
    timings: dict
    config: MatchConfig
    D_src: np.ndarray | None = dataclasses.field(default=None, repr=False)
    D_tgt: np.ndarray | None = dataclasses.field(default=None, repr=False)
    paper: PaperDetails | None = None
    tracked: TrackedDetails | None = None
    repairs: list | None = None
    labels: dict | None = None
    report: dict | None = dataclasses.field(default=None, repr=False)

    @property
    def method(self) -> str:
        """``"paper"`` or ``"tracked"``."""
        return self.config.method

    @property
    def ambiguous(self) -> bool | None:
        """Whether the default method flagged its pick as one to check (`isojax.tracked.choice.ambiguity` at or
        above ``TrackedOptions.ambiguity_threshold``); None for the paper's method or a report without the flag."""
        return None if self.tracked is None else self.tracked.choice.get("ambiguous")

    @property
    def runner_up_map(self) -> np.ndarray | None:
        """``[nv_src]`` the dense map of the hypothesis the choice ranked second (input files' order), as
        ``dense_map``; None when only one hypothesis survived, for the paper's method, or for a report read back."""
        t = self.tracked
        if t is None or t.survivor_maps is None or int(t.choice["runner_up"]) < 0:
            return None
        return t.survivor_maps.get(int(t.choice["runner_up"]))

    @property
    def matches(self) -> np.ndarray:
        """``[c, 2]`` (source vertex, target vertex) of every matched source base, input files' vertex order."""
        ok = self.images >= 0
        return np.stack([self.base_idx_src[ok], self.images[ok]], axis=1)

    @property
    def unmatched_source(self) -> np.ndarray:
        """Source base vertices left without an image (the surplus when there are more source than target bases)."""
        return self.base_idx_src[self.images < 0]

    def to_dict(self, *, dense: bool = False) -> dict:
        """The JSON report (what ``isojax match -o OUT.json`` writes), distances in units of r; see README.md.
        ``dense=True`` (CLI: ``--dense``) adds ``dense_map`` (a list of ints; needs the tracked method)."""
        details = {"paper": self.paper.to_dict()} if self.paper is not None else \
            {"tracked": self.tracked.to_dict()} if self.tracked is not None else {}
        d = {
            **(self.labels or {}),
            "method": self.method,
            "base_idx_src": self.base_idx_src,
            "base_idx_tgt": self.base_idx_tgt,
            "n_source_bases": len(self.base_idx_src),
            "n_target_bases": len(self.base_idx_tgt),
            "images": self.images,
            "matches": self.matches,
            "unmatched_source": self.unmatched_source,
            "radius": self.radius,
            "units": _UNITS,
            "d_iso": self.d_iso,
            "v_iso_max": self.v_iso_max,
            "orientation": self.orientation,
            **({"dense_map": self.dense_map} if dense and self.dense_map is not None else {}),
            **({"repairs": [dict(r) for r in self.repairs]} if self.repairs is not None else {}),
            **details,
            **(self.ground_truth or {}),
            "config": self.config.to_dict(),
            "timings": self.timings,
        }
        return in_units_of_r(_lists(d), self.radius, self.report)

    @classmethod
    def from_dict(cls, d: dict) -> MatchResult:
        """The inverse of `to_dict` (base distance matrices are not in the report: ``D_src``/``D_tgt`` are None):
        ``to_dict(dense=...)`` of the result gives ``d`` back, key for key and digit for digit."""
        report = copy.deepcopy(d)
        d = _scale(d, float(d["radius"]))
        arr = np.asarray
        truth = {k: v for k, v in d.items() if k not in _REPORT_KEYS and k not in _OPTIONAL_KEYS}
        return cls(
            base_idx_src=arr(d["base_idx_src"], np.int64), base_idx_tgt=arr(d["base_idx_tgt"], np.int64),
            images=arr(d["images"], np.int64), radius=float(d["radius"]), d_iso=_nan(d["d_iso"]),
            v_iso_max=_nan(d["v_iso_max"]), orientation=_nan(d["orientation"]),
            dense_map=None if d.get("dense_map") is None else arr(d["dense_map"], np.int64),
            ground_truth=truth or None, timings=d["timings"], config=MatchConfig.from_dict(d["config"]),
            paper=PaperDetails.from_dict(d["paper"]) if "paper" in d else None,
            tracked=TrackedDetails.from_dict(d["tracked"]) if "tracked" in d else None,
            repairs=None if d.get("repairs") is None else [dict(r) for r in d["repairs"]],
            labels={k: d[k] for k in _LABEL_KEYS if k in d} or None, report=report)


#: Keys every report has.
_REPORT_KEYS = frozenset({
    "method", "base_idx_src", "base_idx_tgt", "n_source_bases", "n_target_bases", "images", "matches",
    "unmatched_source", "radius", "units", "d_iso", "v_iso_max", "orientation", "config", "timings"})
#: Keys of a report that name its inputs rather than describe the result (`MatchResult.labels`).
_LABEL_KEYS = ("source", "target", "description")
#: Keys a report may have besides the ground truth's scores.
_OPTIONAL_KEYS = frozenset({"dense_map", "runner_up_map", "repairs", "paper", "tracked", *_LABEL_KEYS})


def _nan(x) -> float:
    return float("nan") if x is None else float(x)


def load_result(path) -> MatchResult:
    """Read a report written by ``isojax match -o OUT.json`` (or `MatchResult.to_dict`) back into a `MatchResult`.

    Raises:
      IsojaxError: the file is missing, not JSON, or not an isojax match report.
    """
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise IsojaxError(f"{path}: no such file; pass the OUT.json that isojax match wrote") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise IsojaxError(f"{path}: not a JSON file ({e}); pass the OUT.json that isojax match wrote") from None
    missing = sorted(_REPORT_KEYS - set(d)) if isinstance(d, dict) else ["everything"]
    if missing:
        raise IsojaxError(f"{path}: not an isojax match report (missing {', '.join(missing[:3])}); pass the OUT.json "
                          "that isojax match wrote (a report of an isojax before 0.2 is read by that version)")
    try:
        return MatchResult.from_dict(d)
    except (TypeError, ValueError, KeyError, IsojaxError) as e:
        raise IsojaxError(f"{path}: a malformed isojax match report ({' '.join(str(e).split())}); re-run isojax "
                          "match") from None
