"""The result of `isojax.match`, its JSON report, and the one place where distances become units of r.

`MatchResult` keeps every distance normalised (a fraction of the shape's maximum geodesic distance) beside the patch
radius r. Reports (``isojax match -o OUT.json``, ``isojax evaluate``'s pairs.jsonl) give distances in units of r, as
the paper's Table 1 does, through `in_units_of_r`; `load_result` reads a report back.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np

from .config import MatchConfig
from .errors import IsojaxError

__all__ = ["MatchResult", "DISTANCE_KEYS", "in_units_of_r", "load_result"]

#: Keys whose values are distances (normalised in Python, units of r in reports), with or without ``_initial``.
DISTANCE_KEYS = frozenset({"d_iso", "v_iso_max", "d_iso_trace", "d_ground", "v_ground_max", "d_ground_floor",
                           "d_ground_sym", "d_ground_symaware", "gt_extension_max", "d_iso_coarse",
                           "d_iso_fine"})

_UNITS = "distances in units of the patch radius r; r is a fraction of the shape's maximum geodesic distance"


def _is_distance(key: str) -> bool:
    return key.removesuffix("_initial") in DISTANCE_KEYS


def _scale(d, factor: float):
    """A copy of dict ``d`` with every distance entry multiplied by ``factor`` (lists of dicts too)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            out[k] = [_scale(x, factor) for x in v]
        elif _is_distance(k) and v is not None:
            out[k] = (np.asarray(v, dtype=np.float64) * factor).tolist() if isinstance(v, (list, np.ndarray)) \
                else float(v) * factor
        else:
            out[k] = v
    return out


def in_units_of_r(d: dict, radius: float, read: dict | None = None) -> dict:
    """A copy of ``d`` with every distance (keys in `DISTANCE_KEYS`, with or without ``_initial``, also inside lists
    of dicts) divided by the patch radius: normalised distances -> units of r.

    ``read``: the report ``d`` was read from (`load_result`), if any. Dividing a value read as ``y`` and stored as
    ``y * r`` by r does not always give ``y`` back in floating point; so a value that is still exactly ``y * r`` is
    written as the ``y`` it was read as, and a report read back and written again is the same file, digit for digit.
    """
    r = float(radius)
    out = {}
    for k, v in d.items():
        was = read.get(k) if isinstance(read, dict) else None
        if isinstance(v, list) and v and isinstance(v[0], dict):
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


@dataclasses.dataclass(frozen=True, eq=False)
class MatchResult:
    """A base-to-base correspondence and its measures. Every distance is normalised (a fraction of the shape's
    maximum geodesic distance); divide by ``radius`` for units of r, or use `to_dict`.

    Attributes:
      base_idx_src, base_idx_tgt: ``[n]``, ``[m]`` base vertices, indices in each input file's own vertex order.
      perm: ``[n]`` matched target base (index into ``base_idx_tgt``) of each source base after greedy, -1 if none.
      perm_initial: ``[n]`` the same for the initial (spectral + Hungarian) matching.
      radius: the patch radius r.
      d_iso_initial, d_iso: D_iso (Eq. 1) before and after greedy.
      v_iso_max_initial, v_iso_max: the worst v_iso (Eq. 2).
      d_iso_trace: ``[n_sweeps + 1]`` D_iso before the greedy and after each sweep.
      n_sweeps: greedy sweeps run; converged: whether the last sweep changed nothing.
      signs: ``[k]`` the chosen sign pattern; sign_scores: ``[2^k]`` L for every pattern (Sec. 4).
      orientation_initial, orientation: fraction of neighboring base triples whose orientation the map keeps (near 0:
        a whole-body left/right mirror flip).
      candidates: one dict per sign pattern taken through assignment and greedy (one, unless
        ``config.flips == "orientation"``), in increasing L: pattern, signs, score, d_iso_initial, d_iso,
        orientation_initial, orientation.
      chosen: index of the chosen candidate.
      ground_truth: None, or the scores of the chosen map against ground truth (`isojax.eval.metrics.score_map`,
        the ``_initial`` entries for the initial map), with ``ground_truth`` (its description) and
        ``gt_extension_max``.
      timings: seconds per stage (``compile``: JIT compilation, counted apart from the stages).
      D_src, D_tgt: ``[n, n]``, ``[m, m]`` base distance matrices (float64); None for a result read from JSON.
      config: the `MatchConfig` used.
      dense_map: ``[nv_src]`` target vertex of every source vertex, both in the input files' vertex order (-1 for a
        vertex dropped with ``largest_component``); None for the paper's method, which maps bases only.
      choice: the tracked method's choice among its hypotheses (`isojax.hypotheses.ChoiceReport.to_dict`: winner,
        runner_up, margin, scores, terms, survivors); None for the paper's method.
      labels: what the report names the inputs by (``source``, ``target``, the demo's ``description``), or None.
      report: the report this result was read from (`load_result`), else None: `to_dict` writes an unchanged
        distance as it was read, so a report read back and written again is the same file.

    With the tracked method (the default), ``base_idx_tgt[i]`` is the target vertex that source base i maps to and
    ``perm`` is the identity; ``d_iso_initial`` is the winning hypothesis's D_iso at the coarse level (base to base)
    and ``orientation_initial`` its orientation at the fine level; ``candidates`` lists every hypothesis.
    """

    base_idx_src: np.ndarray
    base_idx_tgt: np.ndarray
    perm: np.ndarray
    perm_initial: np.ndarray
    radius: float
    d_iso_initial: float
    d_iso: float
    v_iso_max_initial: float
    v_iso_max: float
    d_iso_trace: np.ndarray
    n_sweeps: int
    converged: bool
    signs: np.ndarray
    sign_scores: np.ndarray
    orientation_initial: float
    orientation: float
    candidates: list
    chosen: int
    ground_truth: dict | None
    timings: dict
    D_src: np.ndarray | None
    D_tgt: np.ndarray | None
    config: MatchConfig
    dense_map: np.ndarray | None = None
    choice: dict | None = None
    labels: dict | None = None
    report: dict | None = dataclasses.field(default=None, repr=False)

    @property
    def matches(self) -> np.ndarray:
        """``[c, 2]`` (source vertex, target vertex) pairs after greedy, in the input files' vertex order."""
        ok = self.perm >= 0
        return np.stack([self.base_idx_src[ok], self.base_idx_tgt[self.perm[ok]]], axis=1)

    @property
    def unmatched_source(self) -> np.ndarray:
        """Source base vertices left without a target (the surplus when there are more source than target bases)."""
        return self.base_idx_src[self.perm < 0]

    @property
    def n_shared_targets(self) -> int:
        """Target bases matched to two or more source bases (the paper's moves allow it; ``moves="swap"`` does not)."""
        return int((np.bincount(self.perm[self.perm >= 0], minlength=len(self.base_idx_tgt)) > 1).sum())

    def to_dict(self, *, dense: bool = False) -> dict:
        """The JSON report (what ``isojax match -o OUT.json`` writes), distances in units of r; see README.md.
        ``dense=True`` (CLI: ``--dense``) adds ``dense_map`` (a list of ints; needs the tracked method)."""
        d = {
            **(self.labels or {}),
            "base_idx_src": self.base_idx_src,
            "base_idx_tgt": self.base_idx_tgt,
            "matches": self.matches,
            "perm": self.perm,
            "perm_initial": self.perm_initial,
            "unmatched_source": self.unmatched_source,
            "n_source_bases": len(self.base_idx_src),
            "n_target_bases": len(self.base_idx_tgt),
            "n_shared_targets": self.n_shared_targets,
            "radius": self.radius,
            "units": _UNITS,
            "d_iso_initial": self.d_iso_initial,
            "d_iso": self.d_iso,
            "v_iso_max_initial": self.v_iso_max_initial,
            "v_iso_max": self.v_iso_max,
            "d_iso_trace": self.d_iso_trace,
            "n_sweeps": self.n_sweeps,
            "converged": self.converged,
            "signs": self.signs.astype(int),
            "sign_scores": self.sign_scores,
            "orientation_initial": self.orientation_initial,
            "orientation": self.orientation,
            "candidates": self.candidates,
            "chosen": self.chosen,
            **({} if self.choice is None else {"choice": self.choice}),
            **({"dense_map": self.dense_map} if dense and self.dense_map is not None else {}),
            **(self.ground_truth or {}),
            "config": dataclasses.asdict(self.config),
            "timings": self.timings,
        }
        return in_units_of_r({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()},
                             self.radius, self.report)

    @classmethod
    def from_dict(cls, d: dict) -> MatchResult:
        """The inverse of `to_dict` (base distance matrices are not in the report: ``D_src``/``D_tgt`` are None):
        ``to_dict(dense=...)`` of the result gives ``d`` back, key for key and digit for digit."""
        report = copy.deepcopy(d)
        d = _scale(d, float(d["radius"]))
        gt_keys = [k for k in d if k not in _REPORT_KEYS and k not in _LABEL_KEYS + ("choice", "dense_map")]
        config = dict(d["config"])
        if "curvature_weights" in config:
            config["curvature_weights"] = tuple(config["curvature_weights"])
        arr = np.asarray
        return cls(
            base_idx_src=arr(d["base_idx_src"], np.int64), base_idx_tgt=arr(d["base_idx_tgt"], np.int64),
            perm=arr(d["perm"], np.int64), perm_initial=arr(d["perm_initial"], np.int64), radius=float(d["radius"]),
            d_iso_initial=d["d_iso_initial"], d_iso=d["d_iso"], v_iso_max_initial=d["v_iso_max_initial"],
            v_iso_max=d["v_iso_max"], d_iso_trace=arr(d["d_iso_trace"], np.float64), n_sweeps=int(d["n_sweeps"]),
            converged=bool(d["converged"]), signs=arr(d["signs"], np.float32),
            sign_scores=arr(d["sign_scores"], np.float64),
            orientation_initial=_nan(d["orientation_initial"]), orientation=_nan(d["orientation"]),
            candidates=d["candidates"], chosen=int(d["chosen"]),
            ground_truth={k: d[k] for k in gt_keys} or None, timings=d["timings"], D_src=None, D_tgt=None,
            config=MatchConfig(**config),
            dense_map=None if d.get("dense_map") is None else arr(d["dense_map"], np.int64), choice=d.get("choice"),
            labels={k: d[k] for k in _LABEL_KEYS if k in d} or None, report=report)


#: Keys of a report that name its inputs rather than describe the result (`MatchResult.labels`).
_LABEL_KEYS = ("source", "target", "description")


_REPORT_KEYS = frozenset({
    "base_idx_src", "base_idx_tgt", "matches", "perm", "perm_initial", "unmatched_source", "n_source_bases",
    "n_target_bases", "n_shared_targets", "radius", "units", "d_iso_initial", "d_iso", "v_iso_max_initial",
    "v_iso_max", "d_iso_trace", "n_sweeps", "converged", "signs", "sign_scores", "orientation_initial",
    "orientation", "candidates", "chosen", "config", "timings"})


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
                          "that isojax match wrote")
    try:
        return MatchResult.from_dict(d)
    except (TypeError, ValueError, KeyError) as e:
        raise IsojaxError(f"{path}: a malformed isojax match report ({e}); re-run isojax match") from None
