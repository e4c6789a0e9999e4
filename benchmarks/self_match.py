"""A shape against its own shuffled, rigidly moved copy, with the default method: the direct error at the bases, the
dense error, and how much of the dense map equals the shuffle, with the exact-isometry snap (the default) and
without it (``TrackedOptions(exact_isometry=False)``) in the same run. One shape per dataset of ../shared/data (the
first pair's source).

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
    print("| dataset | shape | vertices | seed | snap | fired | direct D_ground | worst | dense error "
          "| dense = shuffle | s |")
    print("|---|---|---:|---:|---|---|---:|---:|---:|---:|---:|")
    runs: dict = {True: [], False: []}
    for ds in DATASETS:
        path = isojax.open_dataset(DATA / ds).pairs(limit=1)[0].source
        mesh = isojax.load_mesh(path)
        for seed in seeds:
            moved = shuffle_and_move(mesh, seed=seed)
            inv = inverse_permutation(moved.order)
            truth = VertexMap(np.arange(mesh.n_vertices), inv, "shuffle")
            for snap in (True, False):
                config = isojax.MatchConfig(seed=seed, tracked=isojax.TrackedOptions(exact_isometry=snap))
                t = time.perf_counter()
                r = isojax.match(mesh, moved.mesh, config, ground_truth=truth)
                sec = time.perf_counter() - t
                g = r.ground_truth
                run = dict(err=g["d_ground"] / r.radius, dense=g["dense_mean"],
                           exact=float(np.mean(r.dense_map == inv)), fired=r.tracked.exact_isometry)
                runs[snap].append(run)
                print(f"| {ds} | {Path(path).name} | {mesh.n_vertices} | {seed} | {'on' if snap else 'off'} | "
                      f"{'yes' if run['fired'] else 'no'} | {run['err']:.4f}r | {g['v_ground_max'] / r.radius:.4f}r | "
                      f"{run['dense']:.4f} | {100 * run['exact']:.2f}% | {sec:.1f} |", flush=True)
    print()
    for snap, rs in runs.items():
        err, dense, exact = (np.array([r[k] for r in rs]) for k in ("err", "dense", "exact"))
        print(f"snap {'on ' if snap else 'off'}: {len(rs)} runs, fired on {sum(r['fired'] for r in rs)}; direct "
              f"D_ground mean {err.mean():.4f}r, max {err.max():.4f}r; dense error mean {dense.mean():.4f}, max "
              f"{dense.max():.4f}; dense map equal to the shuffle on {100 * exact.mean():.2f}% of vertices on average, "
              f"{100 * exact.min():.2f}% at least")
    return 0


if __name__ == "__main__":
    sys.exit(main())
