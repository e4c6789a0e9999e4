"""Does the choice's margin warn of a wrong pick? Read off `choice_records.py` output (every survivor finished).

    python benchmarks/choice_margin.py   # docs/results/choice: the 144 runs, the 48 hard ones, 300 cross-subject

For each run, the default method's pick (ZoomOut finishes the survivors within `TrackedOptions.zoomout_gap` of the
best on their trilaterated maps, the choice made among them) and its margin: the runner-up's score less the winner's
(among the finished contenders; on the trilaterated maps for a lone contender). For thresholds t, the share of wrong
picks (confused: direct D_ground > 2r) and of right picks whose margin is below t: a warning flag must catch at least
90% of the first and at most 10% of the second (the flip issue's target).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from choice_table import W, first_scores, load  # noqa: E402

from isojax.config import TrackedOptions  # noqa: E402
from isojax.tracked.choice import choose  # noqa: E402

ROOT = Path(__file__).resolve().parents[1] / "docs" / "results" / "choice"
GROUPS = {"the 144 runs": "runs_seed*.jsonl", "48 hard runs": "hard_seed*.jsonl",
          "300 cross-subject FAUST": "faust_cross_seed*.jsonl"}
THRESHOLDS = (0.05, 0.1, 0.2, 0.3, 0.5, 0.9, 1.2)


def pick_and_margin(r: dict, gap: float) -> tuple[dict, float]:
    c = r["choice"]
    finished = {int(k): v for k, v in c.get("zoomout_terms", c["terms"]).items()}
    first = first_scores(r)
    order = sorted(first, key=first.get)
    best = first[order[0]]
    top = [h for h in order if first[h] - best <= gap]
    if len(top) == 1:
        return r["survivors"][str(top[0])], first[order[1]] - best if len(order) > 1 else float("inf")
    ch = choose(finished, W, top)
    s = sorted(ch.scores.values())
    return r["survivors"][str(ch.winner)], s[1] - s[0]


def main() -> int:
    gap = TrackedOptions().zoomout_gap
    print(f"zoomout_gap = {gap}; share of wrong / right picks whose margin is below t")
    print("| runs | wrong picks | " + " | ".join(f"t = {t}" for t in THRESHOLDS) + " |")
    print("|---|---:|" + "---:|" * len(THRESHOLDS))
    for name, pattern in GROUPS.items():
        rows = load(str(ROOT / pattern))
        if not rows:
            print(f"| {name} | no records under {ROOT} | |")
            continue
        picks = [pick_and_margin(r, gap) for r in rows]
        wrong = np.array([m for p, m in picks if p["confused"]])
        right = np.array([m for p, m in picks if not p["confused"]])
        cells = [f"{np.mean(wrong < t) if len(wrong) else float('nan'):.0%} / {np.mean(right < t):.0%}"
                 for t in THRESHOLDS]
        print(f"| {name} ({len(rows)}) | {len(wrong)} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
