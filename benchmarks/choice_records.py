"""Everything the tracked method's choice saw, and whether each survivor was right, on the 144 runs of docs/results.md
section 0 (the first 6 pairs of each of the 8 datasets, honest protocol, seeds 0-2, r = 0.1): the data to fit and
test any rule of the choice (or of which hypotheses reach the dense stage) offline, leave one dataset out.

    python benchmarks/choice_records.py OUT.jsonl [--seeds 0 1 2] [--datasets jump faust_5k_bcicp ...] [--hard]
        [--tracked '{"zoomout_all": true}']

One JSON line per run: the pair, dataset and seed; per hypothesis the pre-dense statistics of the result
(``hypotheses``: sign score, coarse and fine D_iso, fine orientation, survived); per survivor its choice terms and its
own scores against the ground truth (direct D_ground at the coarse bases in units of r, confused, dense error); the
winner, runner-up and margin; the stage timings. The runs are the evaluation's: the same shapes, shuffles, motions and
bases (`isojax.eval.protocol.ShapeCache`, the protocol's sampling, ``seed``). Runs already in OUT are skipped.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DATA  # noqa: E402

import isojax  # noqa: E402
from isojax.eval.datasets import open_dataset  # noqa: E402
from isojax.eval.groundtruth import identity_map  # noqa: E402
from isojax.eval.protocol import PROTOCOLS, ShapeCache  # noqa: E402
from isojax.eval.scoring import score_result  # noqa: E402

DATASETS = ["jump", "dance_geomvideo", "vlasic_crane", "vlasic_samba", "faust_5k_bcicp", "tosca_hires",
            "tosca_isometric_5k_bcicp", "sumner_deftransfer"]

#: ``--hard``: 16 pairs harder than the first 6 of each dataset (issue 16): FAUST across its two subjects (000-009
#: against 010-019, another pose each) and the longest pose jumps of the sequences.
HARD = {
    "faust_5k_bcicp": [(f"tr_reg_{i:03d}", f"tr_reg_{10 + (i + 3) % 10:03d}") for i in range(0, 10, 2)]
    + [(f"tr_reg_{10 + i:03d}", f"tr_reg_{(i + 5) % 10:03d}") for i in range(1, 10, 2)],
    "jump": [("1", "200"), ("1", "160")],
    "dance_geomvideo": [("1", "200"), ("25", "175")],
    "vlasic_crane": [("mesh_0000", "mesh_0160")],
    "vlasic_samba": [("mesh_0000", "mesh_0120")],
}


def survivor_scores(result, geo_src, geo_tgt, gt, n_probes: int = 200) -> dict:
    """Each survivor's map scored as if it had won: direct D_ground (units of r), confused, dense error; and how far
    its images lie from the winner's (``from_winner``: the mean target geodesic distance between the two maps' images
    of ``n_probes`` seeded source vertices, units of r; no ground truth in it)."""
    maps = result.tracked.survivor_maps
    win = maps[result.tracked.choice["winner"]]
    probes = np.random.default_rng(0).choice(len(win), min(n_probes, len(win)), replace=False)
    ok = win[probes] >= 0
    rows = geo_tgt.rows(geo_tgt.mesh.from_file_index(win[probes][ok])) / geo_tgt.diameter
    out = {}
    for h, m in maps.items():
        alt = dataclasses.replace(result, images=m[result.base_idx_src], dense_map=m, ground_truth=None)
        s = score_result(alt, geo_src, geo_tgt, gt).ground_truth
        other = geo_tgt.mesh.from_file_index(np.maximum(m[probes][ok], 0))
        out[str(h)] = dict(d_ground=s["d_ground"] / result.radius, confused=s["confused"],
                           dense_mean=s["dense_mean"], dense_within_005=s["dense_within_005"],
                           from_winner=float(rows[np.arange(len(other)), other].mean() / result.radius))
    return out


#: ``--faust-cross``: every pose of FAUST's subject 0 against every pose of its subject 1 (100 pairs).
FAUST_CROSS = [(f"tr_reg_{i:03d}", f"tr_reg_{10 + j:03d}") for i in range(10) for j in range(10)]


def _pairs(name: str, args) -> list:
    ds = open_dataset(DATA / name)
    if not (args.hard or args.faust_cross):
        return ds.pairs(limit=args.per_dataset)
    with tempfile.NamedTemporaryFile("w", suffix=".txt", delete=False) as f:
        f.write("".join(f"{a} {b}\n" for a, b in (FAUST_CROSS if args.faust_cross else HARD[name])))
    try:
        return ds.pairs(pairs_file=f.name)
    finally:
        os.unlink(f.name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--datasets", nargs="+", default=DATASETS)
    ap.add_argument("--per-dataset", type=int, default=6)
    ap.add_argument("--hard", action="store_true", help="the HARD pairs instead of the first --per-dataset")
    ap.add_argument("--faust-cross", action="store_true", help="the 100 FAUST_CROSS pairs instead")
    ap.add_argument("--tracked", default='{"zoomout_all": true}',
                    help="TrackedOptions as JSON (default: every survivor finished by ZoomOut, so that the choice "
                    "among any of them can be read from one run)")
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        print(f"{DATA} not found: this benchmark needs the shared data set", file=sys.stderr)
        return 2
    warnings.simplefilter("ignore")
    out = Path(args.out)
    done = set()
    if out.exists():
        done = {(r["dataset"], r["pair"], r["seed"]) for r in map(json.loads, out.read_text().splitlines())}
    proto = PROTOCOLS["honest"]
    with open(out, "a") as f:
        for seed in args.seeds:
            cache = ShapeCache(seed, proto["shuffle"], proto["move"])
            config = isojax.MatchConfig(tracked=json.loads(args.tracked)).replace(sampling=proto["sampling"], seed=seed)
            names = ["faust_5k_bcicp"] if args.faust_cross else [d for d in args.datasets if not args.hard or d in HARD]
            for name in names:
                for pair in _pairs(name, args):
                    if (name, pair.name, seed) in done:
                        continue
                    geo_src = cache.source(pair.source)
                    geo_tgt, moved = cache.target(pair.target)
                    gt = identity_map(geo_src.mesh.n_input_vertices) if isinstance(pair.ground_truth, str) \
                        else pair.ground_truth
                    if moved is not None:
                        gt = moved.carry(gt)
                    res = isojax.match(geo_src, geo_tgt, config)
                    scored = score_result(res, geo_src, geo_tgt, gt).ground_truth
                    row = dict(dataset=name, pair=pair.name, seed=seed, n_vertices=geo_src.n_vertices,
                               d_ground=scored["d_ground"] / res.radius, confused=scored["confused"],
                               dense_mean=scored["dense_mean"], dense_within_005=scored["dense_within_005"],
                               orientation=res.orientation, hypotheses=res.tracked.hypotheses,
                               choice=res.tracked.choice, survivors=survivor_scores(res, geo_src, geo_tgt, gt),
                               timings=res.timings)
                    f.write(json.dumps(row) + "\n")
                    f.flush()
                    print(f"{name} {pair.name} seed {seed}: D_ground {row['d_ground']:.3f}r dense "
                          f"{row['dense_mean']:.4f} {res.timings['total']:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
