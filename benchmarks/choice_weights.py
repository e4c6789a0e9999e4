"""The choice's weights (`isojax.config.ChoiceWeights`) and `TrackedOptions.zoomout_gap` fitted leave one group out
on `choice_records.py` output, and the picks they give on each held-out group.

    python benchmarks/choice_weights.py 'RUNS*.jsonl' 'HARD*.jsonl' 'CROSS*.jsonl'

The records must hold every survivor finished (``zoomout_all=True``, the default of choice_records.py) and the
evidence of their trilaterated maps (``trilateration_terms``), so that any weights and gap can be replayed: ZoomOut
finishes the survivors whose score on their trilaterated map is within the gap of the best's, and the winner is the
best of those on their finished maps, exactly as `isojax.tracked.method.run` does.

Groups: each dataset of RUNS, the HARD runs, the CROSS runs (FAUST across subjects). For each group held out, the
weights are those of a grid (the mean terms weighted 0 or 1, the median terms 0, 0.5, 1 or 2) with the fewest confused
picks on the other groups, then the lowest mean dense error, among those whose mean dense error on each of the other
groups is at most `TOLERANCE` above the choice before (`BEFORE`); then the gap is the smallest of a grid whose picks on
each of the other groups are confused no more often than finishing every survivor and at most 0.0005 worse in mean
dense error.
The held-out group's picks with those are printed beside the picks of the choice before the median terms (`BEFORE`);
last, the weights and gap most folds chose, and the library's defaults, on every run.
"""

from __future__ import annotations

import collections
import glob
import itertools
import json
import sys

import numpy as np

from isojax.config import ChoiceWeights, TrackedOptions
from isojax.tracked.choice import choose

MEANS = ("spectral_residual", "commutativity", "rigidity", "wks", "curvature")
MEDIANS = ("rigidity_median", "wks_median", "curvature_median")
#: The choice before the median terms: the five means weighted 1, zoomout_gap 0.9; the "before" column.
BEFORE = (dict(spectral_residual=1.0, commutativity=1.0, rigidity=1.0, wks=1.0, curvature=1.0), 0.9)
#: How much worse than `BEFORE` a group's mean dense error may be for weights to be chosen (the speed issue's
#: "accuracy unchanged": not worse by more than 0.002).
TOLERANCE = 0.002
GAPS = (0.1, 0.25, 0.5, 0.75, 0.9, 1.0, 1.5, 2.0, 3.0, float("inf"))


def load(pattern: str, group: str | None) -> list[dict]:
    rows = [prepare(json.loads(line)) for f in sorted(glob.glob(pattern)) for line in open(f)]
    for r in rows:
        r["group"] = group or r["dataset"]
    return rows


def prepare(r: dict) -> dict:
    """A record with its survivors and both maps' terms read once (integer keys), for `picked`; returns it."""
    if "_surv" not in r:
        c = r["choice"]
        r["_surv"] = [int(s) for s in c["survivors"]]
        r["_fin"] = {int(k): v for k, v in c.get("zoomout_terms", c["terms"]).items()}
        r["_tri"] = {int(k): v for k, v in (c.get("trilateration_terms") or {}).items()}
    return r


def pick(r: dict, W: dict, gap: float) -> dict:
    """The scores of the survivor the method picks with weights ``W`` and ``zoomout_gap`` ``gap``."""
    return picked(r, W, gap)[0]


def picked(r: dict, W: dict, gap: float) -> tuple[dict, int]:
    """``(scores of the pick, survivors ZoomOut finishes)`` with weights ``W`` and ``zoomout_gap`` ``gap``."""
    surv = r["_surv"]
    if len(surv) > 1 and gap != float("inf"):
        if not r["_tri"]:
            raise SystemExit(f"{r['pair']}: no trilateration_terms in the record; record it again")
        first = choose(r["_tri"], W, surv).scores
        best = min(first.values())
        surv = [h for h in sorted(first, key=first.get) if first[h] - best <= gap]
    win = surv[0] if len(surv) == 1 else choose(r["_fin"], W, surv).winner
    return r["survivors"][str(win)], len(surv)


def summary(rows: list[dict], W: dict, gap: float) -> tuple[int, float, float, float, float]:
    """(confused, mean direct D_ground in r, mean dense error, mean within 0.05, mean survivors finished) of the
    picks."""
    P, n = zip(*[picked(r, W, gap) for r in rows], strict=True)
    return (sum(p["confused"] for p in P), float(np.mean([p["d_ground"] for p in P])),
            float(np.mean([p["dense_mean"] for p in P])), float(np.mean([p["dense_within_005"] for p in P])),
            float(np.mean(n)))


def grid() -> list[dict]:
    out = []
    for a in itertools.product((0.0, 1.0), repeat=len(MEANS)):
        for b in itertools.product((0.0, 0.5, 1.0, 2.0), repeat=len(MEDIANS)):
            if any(a) or any(b):
                out.append(dict(zip(MEANS + MEDIANS, a + b, strict=True)))
    return out


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    rows = load(args[0], None) + load(args[1], "hard") + load(args[2], "cross")
    groups = sorted({r["group"] for r in rows})
    by = collections.defaultdict(list)
    for r in rows:
        by[r["group"]].append(r)
    old_w, old_gap = BEFORE
    G = grid()
    # every grid point's picks with every survivor finished, per group: (confused, dense error sum)
    acc = {}
    for i, W in enumerate(G):
        acc[i] = {g: (sum(p["confused"] for p in P), sum(p["dense_mean"] for p in P))
                  for g in groups for P in [[pick(r, W, float("inf")) for r in by[g]]]}
    before = {g: summary(by[g], *BEFORE)[2] for g in groups}
    chosen = {}
    for held in groups:
        train = [g for g in groups if g != held]
        n = sum(len(by[g]) for g in train)
        # no training group's mean dense error more than TOLERANCE above the choice before (when any is so)
        ok = [i for i in acc if all(acc[i][g][1] / len(by[g]) <= before[g] + TOLERANCE for g in train)] or list(acc)
        i = min(ok, key=lambda i: (sum(acc[i][g][0] for g in train), sum(acc[i][g][1] for g in train) / n))
        W = G[i]
        full = {g: summary(by[g], W, float("inf")) for g in train}

        def as_good(gap, W=W, full=full, train=train):  # on every training group, as finishing every survivor
            return all((lambda s, f: s[0] <= f[0] and s[2] <= f[2] + 0.0005)(summary(by[g], W, gap), full[g])
                       for g in train)

        gap = next(g for g in GAPS if as_good(g))
        chosen[held] = (tuple(sorted((k, v) for k, v in W.items() if v)), gap)
    print(f"{len(rows)} runs in {len(groups)} groups; the weights and gap chosen without each group, and its picks")
    print("| held-out group | runs | weights chosen on the others | gap | confused: before / held out | "
          "direct D_ground | dense error | within 0.05 | finished |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|")
    tot_old, tot_new = [], []
    for g in groups:
        w, gap = chosen[g]
        old, new = summary(by[g], old_w, old_gap), summary(by[g], dict(w), gap)
        tot_old += [pick(r, old_w, old_gap) for r in by[g]]
        tot_new += [pick(r, dict(w), gap) for r in by[g]]
        ws = ", ".join(f"{k} {v:g}" for k, v in w)
        print(f"| {g} | {len(by[g])} | {ws} | {gap:g} | {old[0]} / {new[0]} | {old[1]:.3f}r / {new[1]:.3f}r | "
              f"{old[2]:.4f} / {new[2]:.4f} | {100 * old[3]:.1f}% / {100 * new[3]:.1f}% | "
              f"{old[4]:.2f} / {new[4]:.2f} |")
    for name, P in (("before", tot_old), ("held out", tot_new)):
        print(f"all {len(P)} runs, {name}: confused {sum(p['confused'] for p in P)}, direct D_ground "
              f"{np.mean([p['d_ground'] for p in P]):.3f}r, dense error {np.mean([p['dense_mean'] for p in P]):.4f}, "
              f"within 0.05 {100 * np.mean([p['dense_within_005'] for p in P]):.1f}%")
    votes = collections.Counter(chosen.values())
    (w, gap), k = votes.most_common(1)[0]
    print(f"chosen by {k} of {len(groups)} folds: weights {dict(w)}, zoomout_gap {gap:g}")
    print("\nin sample: the library's defaults (ChoiceWeights(), TrackedOptions().zoomout_gap) on each group, "
          "against the choice before")
    print("| group | runs | confused: before / now | direct D_ground | dense error | within 0.05 | finished |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    now_w, now_gap = ChoiceWeights().as_dict(), TrackedOptions().zoomout_gap
    now_gap = float("inf") if now_gap is None else now_gap
    within = [r for r in rows if r["group"] not in ("hard", "cross")]
    for g, rs in [(g, by[g]) for g in groups] + [(f"the {len(within)} of section 0", within)]:
        a, b = summary(rs, old_w, old_gap), summary(rs, now_w, now_gap)
        print(f"| {g} | {len(rs)} | {a[0]} / {b[0]} | {a[1]:.3f}r / {b[1]:.3f}r | {a[2]:.4f} / {b[2]:.4f} | "
              f"{100 * a[3]:.1f}% / {100 * b[3]:.1f}% | {a[4]:.2f} / {b[4]:.2f} |")
    for name, (W, g) in (("these", (dict(w), gap)), ("the defaults (ChoiceWeights(), TrackedOptions().zoomout_gap)",
                                                     (ChoiceWeights().as_dict(), TrackedOptions().zoomout_gap))):
        g = float("inf") if g is None else g
        full = summary(rows, W, g)
        print(f"  {name} on all {len(rows)} runs: confused {full[0]}, direct D_ground {full[1]:.3f}r, dense error "
              f"{full[2]:.4f}, within 0.05 {100 * full[3]:.1f}%, survivors finished {full[4]:.2f} (before: "
              f"{summary(rows, old_w, old_gap)[4]:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
