"""The library's default choice (`ChoiceWeights()`, `TrackedOptions().zoomout_gap`) replayed on `choice_records.py`
output: per file, the runs, how many are confused, the mean direct D_ground (units of r), dense error and fraction
within 0.05 of the picks, and the runs with no right survivor at all. No fitting: what the defaults pick.

    python benchmarks/choice_replay.py 'docs/results/choice120/hard_seed*.jsonl' \
        docs/results/choice120/faust_cross_seed0.jsonl
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from choice_weights import load, pick  # noqa: E402

from isojax.config import ChoiceWeights, TrackedOptions  # noqa: E402


def main(argv=None) -> int:
    patterns = sys.argv[1:] if argv is None else argv
    if not patterns:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    W, gap = ChoiceWeights().as_dict(), TrackedOptions().zoomout_gap
    print("| records | runs | confused | direct D_ground | dense error | within 0.05 | no right survivor |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for pattern in patterns:
        rows = load(pattern, None)
        if not rows:
            print(f"| {pattern} | no records | | | | | |")
            continue
        picks = [pick(r, W, gap) for r in rows]
        lost = sum(all(s["confused"] for s in r["survivors"].values()) for r in rows)
        print(f"| {pattern} | {len(rows)} | {sum(p['confused'] for p in picks)} | "
              f"{np.mean([p['d_ground'] for p in picks]):.3f}r | {np.mean([p['dense_mean'] for p in picks]):.4f} | "
              f"{np.mean([p['dense_within_005'] for p in picks]):.1%} | {lost} |")
        for r, p in zip(rows, picks, strict=True):
            if p["confused"]:
                print(f"  confused: {r['dataset']} {r['pair']} seed {r['seed']}: D_ground {p['d_ground']:.2f}r")
    return 0


if __name__ == "__main__":
    sys.exit(main())
