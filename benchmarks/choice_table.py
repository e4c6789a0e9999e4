"""The choice of `TrackedOptions.zoomout_top` read off `choice_records.py` output: for each j, the map the tracked
method picks when ZoomOut finishes the best j survivors (by the choice's evidence on their trilaterated maps), scored
against the ground truth; then j chosen leave one group out.

    python benchmarks/choice_table.py 'RUNS*.jsonl' ['HARD*.jsonl' ['CROSS*.jsonl']]

The records must hold every survivor finished (``zoomout_all=True``, the default of choice_records.py). Groups: the
datasets of RUNS, and the HARD runs as one more group (FAUST across subjects and the long jumps printed apart).

Then `TrackedOptions.zoomout_gap`: ZoomOut finishes the survivors (at most 4) whose score on their trilaterated map
is within g of the best's; for each g of a grid the picks on every group, then g chosen leave one group out (the
datasets of RUNS, HARD and CROSS each a group): the smallest g whose picks on the other groups are confused no more
often than finishing all and at most 0.0005 worse in mean dense error.
"""

from __future__ import annotations

import collections
import glob
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from choice_weights import picked, prepare  # noqa: E402

from isojax.config import ChoiceWeights  # noqa: E402
from isojax.tracked.choice import choose  # noqa: E402

W = ChoiceWeights()
JS = (4, 3, 2, 1)


def load(pattern: str) -> list[dict]:
    return [json.loads(line) for f in sorted(glob.glob(pattern)) for line in open(f)]


def pick(r: dict, j: int) -> dict:
    """The scores of the survivor the method picks when ZoomOut finishes the best ``j``."""
    c = r["choice"]
    surv = [int(s) for s in c["survivors"]]
    # Every survivor finished: their evidence is zoomout_terms, or the choice's own terms when all were contenders.
    finished = {int(k): v for k, v in c.get("zoomout_terms", c["terms"]).items()}
    if j >= len(surv):
        return r["survivors"][str(choose(finished, W, surv).winner)]
    first = first_scores(r)
    top = sorted(first, key=first.get)[:j]
    return r["survivors"][str(top[0] if j == 1 else choose(finished, W, top).winner)]


def first_scores(r: dict) -> dict:
    """Every survivor's choice score on its trilaterated map (with today's weights where the record holds the
    trilaterated maps' terms; else the scores recorded)."""
    c = r["choice"]
    if c.get("trilateration_terms"):
        terms = {int(k): v for k, v in c["trilateration_terms"].items()}
        return choose(terms, W, [int(s) for s in c["survivors"]]).scores
    if "trilateration_scores" in c:
        return {int(k): v for k, v in c["trilateration_scores"].items()}
    return choose({int(k): v for k, v in c["terms"].items()}, W, [int(s) for s in c["survivors"]]).scores


def pick_gap(r: dict, g: float) -> tuple[dict, int]:
    """``(scores of the pick, survivors finished)`` when ZoomOut finishes those within ``g`` of the best."""
    return picked(prepare(r), W.as_dict(), g)


GAPS = (0.1, 0.25, 0.5, 0.75, 0.9, 1.0, 1.5, 2.0, float("inf"))


def gap_section(groups: dict[str, list[dict]]) -> None:
    def acc(rs, g):
        P = [pick_gap(r, g) for r in rs]
        return (sum(p["confused"] for p, _ in P), float(np.mean([p["dense_mean"] for p, _ in P])),
                float(np.mean([n for _, n in P])))

    print("\nzoomout_gap g: confused / mean dense error / survivors finished (mean), per group of runs")
    print("| g | " + " | ".join(f"{k} ({len(v)} runs)" for k, v in groups.items()) + " |")
    print("|---|" + "---:|" * len(groups))
    for g in GAPS:
        cells = [f"{c} / {d:.4f} / {n:.2f}" for c, d, n in (acc(v, g) for v in groups.values())]
        print(f"| {'all' if g == float('inf') else g} | " + " | ".join(cells) + " |")
    everything = [dict(r, group=r.get("group", k)) for k, v in groups.items() for r in v]
    print("\nleave one group out: zoomout_gap = the smallest g whose picks on the other groups are confused no more "
          "often than finishing all and at most 0.0005 worse in mean dense error")
    for grp in sorted({r["group"] for r in everything}):
        train = [r for r in everything if r["group"] != grp]
        test = [r for r in everything if r["group"] == grp]
        c0, d0, _ = acc(train, float("inf"))
        g = next(g for g in GAPS if (lambda c, d, n: c <= c0 and d <= d0 + 0.0005)(*acc(train, g)))
        (c, d, n), (ca, da, na) = acc(test, g), acc(test, float("inf"))
        print(f"  {grp}: zoomout_gap={g}; held out {len(test)} runs: confused {c} (all finished {ca}), dense error "
              f"{d:.4f} (all finished {da:.4f}), survivors finished {n:.2f} of {na:.2f}")


def table(rows: list[dict]) -> None:
    by = collections.defaultdict(list)
    for r in rows:
        by[r["group"]].append(r)
    by["all"] = rows
    print("| dataset | runs | confused: all 4 / best 3 / best 2 / best 1 | direct D_ground: all 4 / best 3 / best 2 | "
          "dense error: all 4 / best 3 / best 2 | within 0.05: all 4 / best 3 / best 2 |")
    print("|---|---:|---:|---:|---:|---:|")
    for g in sorted(by, key=lambda x: (x == "all", x)):
        P = {j: [pick(r, j) for r in by[g]] for j in JS}
        conf = " / ".join(str(sum(x["confused"] for x in P[j])) for j in JS)
        dg = " / ".join(f"{np.mean([x['d_ground'] for x in P[j]]):.3f}r" for j in JS[:3])
        de = " / ".join(f"{np.mean([x['dense_mean'] for x in P[j]]):.4f}" for j in JS[:3])
        w5 = " / ".join(f"{100 * np.mean([x['dense_within_005'] for x in P[j]]):.1f}%" for j in JS[:3])
        print(f"| {g} | {len(by[g])} | {conf} | {dg} | {de} | {w5} |")
    for j in JS[1:]:
        differ = sum(pick(r, j) is not pick(r, 4) for r in rows)
        print(f"best {j}: the winner differs from finishing all on {differ} of {len(rows)} runs")


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args:
        print(__doc__, file=sys.stderr)
        return 2
    rows = load(args[0])
    for r in rows:
        r["group"] = r["dataset"]
    hard = load(args[1]) if len(args) > 1 else []
    for r in hard:
        r["group"] = "hard: FAUST across subjects" if r["dataset"] == "faust_5k_bcicp" else \
            "hard: long jumps (4 sequences)"
    print(f"{len(rows)} runs")
    table(rows)
    if hard:
        print(f"\n{len(hard)} hard runs")
        table(hard)

    def acc(rs, j):
        s = [pick(r, j) for r in rs]
        return sum(x["confused"] for x in s), float(np.mean([x["dense_mean"] for x in s]))

    def ok(rs, j):
        (c, d), (c0, d0) = acc(rs, j), acc(rs, 4)
        return c <= c0 and d <= d0 + 0.001

    print("\nleave one group out: zoomout_top = the smallest j whose picks on the other groups are confused no more "
          "often than finishing all and at most 0.001 worse in mean dense error")
    everything = rows + [dict(r, group="hard") for r in hard]
    for g in sorted({r["group"] for r in everything}):
        train = [r for r in everything if r["group"] != g]
        test = [r for r in everything if r["group"] == g]
        j = next(j for j in (1, 2, 3, 4) if ok(train, j))
        (c, e), (c0, e0) = acc(test, j), acc(test, 4)
        print(f"  {g}: zoomout_top={j}; held out {len(test)} runs: confused {c} (all finished {c0}), dense error "
              f"{e:.4f} (all finished {e0:.4f})")
    cross = load(args[2]) if len(args) > 2 else []
    for r in cross:
        r["group"] = "FAUST across subjects (all 100 pairs)"
    groups = {"the 144": rows}
    if hard:
        groups["hard"] = [dict(r, group="hard") for r in hard]
    if cross:
        groups["cross-subject FAUST"] = cross
    gap_section(groups)
    return 0


if __name__ == "__main__":
    sys.exit(main())
