"""The closing table of the default (tracked) method: per dataset, confusions, direct and symmetric-aware D_ground,
dense error and time, beside the paper's method, its flips="orientation" and pyFM ZoomOut, from the pairs.jsonl files
that `benchmarks/eval_all.py` wrote (one folder per seed).

    python benchmarks/tracked_table.py RUN_DIR [RUN_DIR ...] [--peers-from DIR]   # e.g. results/s0 results/s1

``--peers-from DIR``: take the peer methods' records (ZoomOut) from DIR's run only, e.g. an earlier run of the same
seed with ``--peers zoomout-orient`` (a peer does not depend on isojax's options; the seed fixes the shuffles).

Units of r (r = 0.1); dense errors in units of sqrt(target area) (Princeton). Confused: direct D_ground > 2r.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

METHODS = {"isojax": "isojax (default)", "paper L2": "paper", "paper L2 +orientation": "paper +orientation",
           "zoomout-orient": "ZoomOut +orient"}


def main(argv=None) -> int:
    args = list(argv if argv is not None else sys.argv[1:])
    peers_from = None
    if "--peers-from" in args:
        i = args.index("--peers-from")
        peers_from = Path(args[i + 1])
        del args[i:i + 2]

    def read(d):
        out = []
        for f in sorted(Path(d).glob("honest/*/pairs.jsonl")):
            out += [dict(json.loads(line), dataset=f.parent.name) for line in f.read_text().splitlines()]
        return out

    rows = [r for d in args for r in read(d) if peers_from is None or r["method"] != "zoomout-orient"]
    if peers_from is not None:
        rows += [r for r in read(peers_from) if r["method"] == "zoomout-orient"]
    if not rows:
        print("no pairs.jsonl under the given folders", file=sys.stderr)
        return 2
    datasets = list(dict.fromkeys(r["dataset"] for r in rows)) + ["all"]
    print("| dataset | method | runs | confused | direct D_ground | sym-aware D_ground | dense error | within 0.05 "
          "| s/pair (median) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for ds in datasets:
        for m, label in METHODS.items():
            sel = [r for r in rows if r["method"] == m and (ds == "all" or r["dataset"] == ds)]
            if not sel:
                continue
            conf = sum(bool(r["confused"]) for r in sel)
            dg = np.mean([r["d_ground"] for r in sel])
            sym = [r["d_ground_symaware"] for r in sel if "d_ground_symaware" in r]
            dense = [r["dense_mean"] for r in sel if "dense_mean" in r]
            w05 = [r["dense_within_005"] for r in sel if "dense_within_005" in r]
            sec = np.median([r["seconds"] for r in sel])
            print(f"| {ds} | {label} | {len(sel)} | {conf} | {dg:.3f}r | "
                  f"{f'{np.mean(sym):.3f}r ({len(sym)})' if sym else '-'} | "
                  f"{f'{np.mean(dense):.4f}' if dense else '-'} | {f'{100 * np.mean(w05):.1f}%' if w05 else '-'} | "
                  f"{sec:.2f} |")
    mine = [r for r in rows if r["method"] == "isojax"]
    print(f"\nisojax (default), {len(mine)} runs: confused {sum(bool(r['confused']) for r in mine)}; "
          f"choice margin below 0.05 on {sum((r.get('margin') or 0) < 0.05 for r in mine)} runs")
    for r in mine:
        if r["confused"]:
            print(f"  confused: {r['dataset']} {r['pair']} seed {r['seed']}: D_ground {r['d_ground']:.2f}r, "
                  f"orientation {r['orientation']:.2f}, margin {r.get('margin')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
