"""A shape against its own shuffled, rigidly moved copy, with the default method: the direct error at the bases and
how much of the dense map equals the shuffle. One shape per dataset of ../shared/data (the first pair's source).

    python benchmarks/self_match.py [--seeds 0,1,2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

import isojax
from isojax.eval.groundtruth import VertexMap
from isojax.eval.protocol import shuffle_and_move
from isojax.geometry.mesh import inverse_permutation

DATA = Path(os.environ.get("ISOJAX_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
DATASETS = ["jump", "dance_geomvideo", "vlasic_crane", "vlasic_samba", "faust_5k_bcicp", "tosca_hires",
            "tosca_isometric_5k_bcicp", "sumner_deftransfer"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        print(f"{DATA} not found: this benchmark needs the shared data set", file=sys.stderr)
        return 2
    seeds = [int(s) for s in args.seeds.split(",")]
    print("| dataset | shape | vertices | seed | direct D_ground | worst | dense = shuffle | s |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    errs, exact = [], []
    for ds in DATASETS:
        path = isojax.open_dataset(DATA / ds).pairs(limit=1)[0].source
        mesh = isojax.load_mesh(path)
        for seed in seeds:
            moved = shuffle_and_move(mesh, seed=seed)
            inv = inverse_permutation(moved.order)
            truth = VertexMap(np.arange(mesh.n_vertices), inv, "shuffle")
            t = time.perf_counter()
            r = isojax.match(mesh, moved.mesh, isojax.MatchConfig(seed=seed), ground_truth=truth)
            sec = time.perf_counter() - t
            g = r.ground_truth
            errs.append(g["d_ground"] / r.radius)
            exact.append(float(np.mean(r.dense_map == inv)))
            print(f"| {ds} | {Path(path).name} | {mesh.n_vertices} | {seed} | {errs[-1]:.4f}r | "
                  f"{g['v_ground_max'] / r.radius:.4f}r | {100 * exact[-1]:.2f}% | {sec:.1f} |", flush=True)
    print(f"\n{len(errs)} runs: direct D_ground mean {np.mean(errs):.4f}r, max {np.max(errs):.4f}r; dense map equal to "
          f"the shuffle on {100 * np.mean(exact):.2f}% of vertices on average, {100 * np.min(exact):.2f}% at least")
    return 0


if __name__ == "__main__":
    sys.exit(main())
