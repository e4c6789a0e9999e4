"""isojax against the plain NumPy baseline on the pose pairs in ../shared/data, honest protocol.

Each target's vertex order is shuffled (seeded) and it is moved rigidly; bases are sampled independently on each shape;
the ground truth (identity for these same-connectivity sequences) is permuted with the target. All distances are in
units of r. A map counts as a whole-body flip when its D_ground exceeds 2r (its bases land, on average, more than a
fifth of the body's maximum geodesic distance from their true images); "mirror" flips also reverse the surface's
orientation (orientation < 0.5), "rotation" flips keep it.

    python benchmarks/eval_pose_pairs.py [--radius 0.1] [--sampling random lowest] [--limit N] [--out FILE.jsonl]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import baseline_numpy  # noqa: E402

import isojax  # noqa: E402
from isojax.eval.groundtruth import identity_map  # noqa: E402
from isojax.eval.protocol import shuffle_and_move  # noqa: E402
from isojax.stages.assignment import linear_assignment  # noqa: E402
from isojax.stages.batch import pad_pair, refine_stage, spectral_stage  # noqa: E402

DATA = Path(os.environ.get("ISOJAX_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))

SEQUENCES = {
    "jump": ["1", "40", "80", "120", "160", "200"],
    "dance_geomvideo": ["1", "25", "50", "75", "100", "125", "150", "175", "200"],
    "vlasic_crane": [f"mesh_{i:04d}" for i in range(0, 161, 20)],
    "vlasic_samba": [f"mesh_{i:04d}" for i in range(0, 161, 20)],
}
TOSCA = {"cat": [0, 1, 2, 3], "dog": [0, 1, 2, 3, 5], "wolf": [0, 1, 2], "centaur": [0, 1, 2, 5],
         "horse": [0, 7, 10, 14]}


def pose_pairs() -> list[tuple[str, Path, Path]]:
    """Frame 0 of each sequence against every other frame, and consecutive frames; TOSCA: first pose vs the rest."""
    pairs = []
    for seq, frames in SEQUENCES.items():
        f = [DATA / seq / (x + ".obj") for x in frames]
        pairs += [(seq, f[0], g) for g in f[1:]]
        pairs += [(seq, a, b) for a, b in zip(f[1:-1], f[2:], strict=True)]
    for cls, ids in TOSCA.items():
        f = [DATA / "tosca_hires" / f"{cls}{i}.off" for i in ids]
        pairs += [("tosca_hires", f[0], g) for g in f[1:]]
    return pairs


def baseline_scores(res, gt_tgt, radius):
    out = {"time": res["timings"]["total"], "d_iso_initial": res["d_iso0"] / radius, "d_iso": res["d_iso"] / radius,
           "n_bases": [len(res["src_bases"]), len(res["tgt_bases"])]}
    for tag, p in (("_initial", res["perm0"]), ("", res["perm"])):
        g = baseline_numpy.ground_truth_scores(res, gt_tgt, p)
        out["d_ground" + tag] = g["D_ground"] / radius
        out["v_ground_max" + tag] = g["v_ground_max"] / radius
        if tag == "":
            out["d_ground_floor"] = g["floor"] / radius
    vi = baseline_numpy.v_iso_all(res["perm"], res["D_src"], res["D_tgt"])
    out["v_iso_max"] = float(np.nanmax(vi)) / radius
    return out


def same_bases_check(res) -> bool:
    """isojax's kernels on the baseline's own base distances: the same initial map and the same greedy result?"""
    x = pad_pair(res["D_src"], res["D_tgt"])
    spec = spectral_stage(x.D_src, x.D_tgt, x.mask_src, x.mask_tgt)
    p0 = linear_assignment(np.asarray(spec.cost[0]), x.mask_src, x.mask_tgt)
    g = refine_stage(x.D_src, x.D_tgt, p0[None].astype(np.int32), x.mask_src, x.mask_tgt,
                     neighbor_cutoff=2.0 * res["radius"])
    n = x.n
    return bool(np.array_equal(p0[:n], res["perm0"]) and np.array_equal(np.asarray(g.perm[0])[:n], res["perm"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=0.1)
    ap.add_argument("--sampling", nargs="+", default=["random", "lowest"])
    ap.add_argument("--limit", type=int, default=None, help="first N pairs only")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                    help="each pair is run once per seed; pair k, seed s samples with seed 1000 s + k")
    ap.add_argument("--out", default=None, help="write one JSON line per pair, seed and method")
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        print(f"{DATA} not found: this benchmark needs the shared data set", file=sys.stderr)
        return 2
    pairs = pose_pairs()[: args.limit]
    rows, same = [], []
    for k, (ds, a, b) in enumerate(pairs):
        src = isojax.MeshGeodesics(isojax.load_mesh(a))
        moved = shuffle_and_move(b, seed=1000 + k)
        tgt = isojax.MeshGeodesics(moved.mesh)
        gt = moved.carry(identity_map(src.n_vertices))
        gt_vertex = np.empty(src.n_vertices, dtype=np.int64)
        gt_vertex[gt.src] = gt.tgt
        for s in args.seeds:
            seed = 1000 * s + k  # a different draw for every pair: pairs share source meshes
            for sampling in args.sampling:
                base = dict(dataset=ds, source=a.name, target=b.name, sampling=sampling, radius=args.radius,
                            seed=seed)
                for method, flips in (("isojax", "paper"), ("isojax+orient", "orientation")):
                    cfg = isojax.MatchConfig.paper(radius=args.radius, sampling=sampling, seed=seed, flips=flips)
                    t = time.perf_counter()
                    r = isojax.match(src, tgt, cfg, ground_truth=gt)
                    el = time.perf_counter() - t
                    g = r.to_dict()  # units of r
                    rows.append(dict(base, method=method, time=el, n_bases=[g["n_source_bases"],
                                                                           g["n_target_bases"]],
                                     d_iso_initial=g["paper"]["d_iso_initial"],
                                     **{k: g[k] for k in ("d_iso", "v_iso_max", "d_ground_initial", "d_ground",
                                                          "v_ground_max", "d_ground_floor", "orientation")},
                                     sweeps=r.paper.n_sweeps))
                res = baseline_numpy.baseline_match(src.mesh.vertices, src.mesh.faces, tgt.mesh.vertices,
                                                    tgt.mesh.faces, radius=args.radius, sampling=sampling, seed=seed)
                res["radius"] = args.radius
                rows.append(dict(base, method="numpy-baseline", **baseline_scores(res, gt_vertex, args.radius)))
                same.append(same_bases_check(res))
                for row in rows[-3:]:
                    print(f"{ds:15s} {a.stem:>9s}->{b.stem:<9s} {sampling:6s} s{seed:<5d} {row['method']:14s} "
                          f"n={row['n_bases'][0]:3d}/{row['n_bases'][1]:3d} "
                          f"Diso {row['d_iso_initial']:.3f}->{row['d_iso']:.3f} "
                          f"Dg {row['d_ground_initial']:.2f}->{row['d_ground']:.2f} "
                          f"floor {row['d_ground_floor']:.2f} vg* {row['v_ground_max']:.2f} t {row['time']:.2f}s",
                          flush=True)
    if args.out:
        with open(args.out, "w") as f:
            for row in rows:
                f.write(json.dumps(row) + "\n")
    print_summary(rows)
    print(f"\nisojax's kernels on the baseline's own bases gave the baseline's initial and final maps exactly on "
          f"{sum(same)}/{len(same)} runs")
    cmd = " ".join(["python benchmarks/eval_pose_pairs.py", *(argv if argv is not None else sys.argv[1:])])
    print(f"Command: `{cmd}`")
    return 0


def print_summary(rows) -> None:
    print("\nmeans over pairs and seeds (units of r), +- one standard error; flips: D_ground > 2r (mirror: also "
          "orientation < 0.5)")
    print(f"{'sampling':8s} {'method':15s} {'runs':>5s} {'Diso0':>6s} {'Diso':>12s} {'v_iso*':>6s} {'Dg0':>6s} "
          f"{'Dg':>11s} {'vg*':>6s} {'floor':>6s} {'Dg(no flip)':>11s} {'flips':>8s} {'mirror':>6s} {'time':>6s}")
    for sampling in dict.fromkeys(r["sampling"] for r in rows):
        for method in dict.fromkeys(r["method"] for r in rows):
            sel = [r for r in rows if r["sampling"] == sampling and r["method"] == method]
            if not sel:
                continue

            def mean(key, sel=sel):
                return float(np.mean([r[key] for r in sel]))

            def pm(key, sel=sel):
                v = np.array([r[key] for r in sel])
                return f"{v.mean():.3f}+-{v.std(ddof=1) / np.sqrt(len(v)):.3f}"

            flips = [r for r in sel if r["d_ground"] > 2.0]
            mirror = [r for r in flips if r.get("orientation", np.nan) < 0.5]
            ok = [r["d_ground"] for r in sel if r["d_ground"] <= 2.0]
            print(f"{sampling:8s} {method:15s} {len(sel):5d} {mean('d_iso_initial'):6.3f} {pm('d_iso'):>12s} "
                  f"{mean('v_iso_max'):6.3f} {mean('d_ground_initial'):6.2f} {pm('d_ground'):>11s} "
                  f"{mean('v_ground_max'):6.2f} {mean('d_ground_floor'):6.2f} "
                  f"{(np.mean(ok) if ok else float('nan')):11.2f} {len(flips):3d}/{len(sel):<4d} "
                  f"{(len(mirror) if method != 'numpy-baseline' else '-'):>6} {mean('time'):6.2f}")


if __name__ == "__main__":
    sys.exit(main())
