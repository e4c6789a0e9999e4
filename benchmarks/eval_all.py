"""`isojax evaluate` over the eight datasets of ../shared/data, both protocols, with the peers, and one combined table.

    python benchmarks/eval_all.py [--out results] [--per-dataset 6] [--peers gw,entropic-gw,zoomout]
        [--protocols honest paper] [--radius 0.1] [--seed 0] [--tracked '{"zoomout": [10, 80, 10]}']

Writes OUT/PROTOCOL/DATASET/{pairs.jsonl,summary.md,princeton.csv,princeton.png} and OUT/PROTOCOL/summary.md (all
datasets, and all pairs together), then prints the combined tables.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import isojax
from isojax.eval.evaluation import run_evaluation
from isojax.eval.reports import summary_markdown, write_reports

DATA = Path(os.environ.get("ISOJAX_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
DATASETS = ["jump", "dance_geomvideo", "vlasic_crane", "vlasic_samba", "faust_5k_bcicp", "tosca_hires",
            "tosca_isometric_5k_bcicp", "sumner_deftransfer"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--per-dataset", type=int, default=6, help="pairs per dataset (the first N, groups in turn)")
    ap.add_argument("--peers", default="gw,entropic-gw,zoomout-orient")
    ap.add_argument("--protocols", nargs="+", default=["honest", "paper"])
    ap.add_argument("--datasets", nargs="+", default=DATASETS)
    ap.add_argument("--radius", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tracked", default="{}", help="TrackedOptions of the default method, as JSON (a variant)")
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        print(f"{DATA} not found: this benchmark needs the shared data set", file=sys.stderr)
        return 2
    peers = tuple(p for p in args.peers.split(",") if p)
    cmd = "python benchmarks/eval_all.py " + " ".join(argv if argv is not None else sys.argv[1:])
    for protocol in args.protocols:
        rows = []
        for ds in args.datasets:
            out = Path(args.out) / protocol / ds
            t = time.perf_counter()
            # Table 1's protocol reproduces the paper's method; the honest one runs the default method beside it.
            config = isojax.MatchConfig.paper(radius=args.radius) if protocol == "paper" else isojax.MatchConfig(
                radius=args.radius, tracked=json.loads(args.tracked))
            rows += run_evaluation(DATA / ds, out, limit=args.per_dataset, protocol=protocol, config=config,
                                   seed=args.seed, peers=peers)
            print(f"{protocol} {ds}: {time.perf_counter() - t:.0f} s", file=sys.stderr, flush=True)
        top = Path(args.out) / protocol
        write_reports(rows, top, title=f"all datasets, protocol {protocol}, seed {args.seed}")
        everything = [dict(r, dataset="all") for r in rows]
        text = summary_markdown(rows, f"{protocol} protocol, r = {args.radius}, seed {args.seed}")
        text += "\n" + summary_markdown(everything, "all pairs together").split("\n", 2)[2]
        text += f"\nProduced by: `{cmd}`\n"
        (top / "summary.md").write_text(text)  # replaces write_reports' one with the per-dataset + overall tables
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
