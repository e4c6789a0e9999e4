"""Warm time of the default method on clean meshes, this checkout against another git revision, in one run.

    python benchmarks/bench_versions.py REV [--repeats 3]

REV is checked out into a temporary git worktree; each version runs in its own Python process (importing isojax from
its tree), the two alternating ``--repeats`` times on the same pairs (FAUST 5K, clean, honest protocol seed 0), so a
busy machine slows both alike. Each process compiles on a warm-up pair first, then times each pair from its arrays
(Dijkstra, hypotheses, dense map: everything). Prints each pair's median seconds over the repeats for each
version, and the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("ISOJAX_DATA", HERE.parent / "shared" / "data"))
FAUST = DATA / "faust_5k_bcicp" / "vtx_5k"
WARMUP = (10, 11)
PAIRS = [(0, 1), (2, 3), (4, 5)]

CHILD = r"""
import json, sys, time, warnings
import numpy as np, trimesh, isojax
from isojax.eval.protocol import shuffle_and_move
folder, warm, pairs = sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3])
def arrays(i):
    m = trimesh.load(f"{folder}/tr_reg_{i:03d}.off", process=False)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
warnings.simplefilter("ignore")
isojax.match(arrays(warm[0]), shuffle_and_move(arrays(warm[1]), seed=0).mesh)
out = []
for a, b in pairs:
    src, tgt = arrays(a), shuffle_and_move(arrays(b), seed=0).mesh
    t = time.perf_counter()
    isojax.match(src, tgt)
    out.append(time.perf_counter() - t)
print(json.dumps(out))
"""


def times(tree: Path) -> list[float]:
    env = dict(os.environ, PYTHONPATH=str(tree), JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    p = subprocess.run([sys.executable, "-c", CHILD, str(FAUST), json.dumps(WARMUP), json.dumps(PAIRS)],
                       capture_output=True, text=True, env=env, cwd=tempfile.gettempdir(), check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev", help="the git revision to compare against (e.g. a commit before a change)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    if not FAUST.is_dir():
        print(f"{FAUST} not found: this benchmark needs the shared data set", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp) / "other"
        subprocess.run(["git", "-C", str(HERE), "worktree", "add", "--detach", "-q", str(other), args.rev], check=True)
        try:
            runs = {"this": [], args.rev: []}
            for i in range(args.repeats):
                for name, tree in (("this", HERE), (args.rev, other)):
                    t = times(tree)
                    runs[name].append(t)
                    print(f"  repeat {i} {name}: " + ", ".join(f"{x:.2f}" for x in t) + " s", flush=True)
        finally:
            subprocess.run(["git", "-C", str(HERE), "worktree", "remove", "--force", str(other)], check=False)
    med = {k: np.median(np.array(v), axis=0) for k, v in runs.items()}  # [pairs]: each pair's median over repeats
    print(f"\n| pair | this (s) | {args.rev} (s) | ratio |\n|---|---:|---:|---:|")
    for (a, b), x, y in zip(PAIRS, med["this"], med[args.rev], strict=True):
        print(f"| tr_reg_{a:03d} -> tr_reg_{b:03d} | {x:.2f} | {y:.2f} | {x / y:.2f} |")
    total = {k: float(v.sum()) for k, v in med.items()}
    print(f"| all ({args.repeats} repeats, medians summed) | {total['this']:.2f} | {total[args.rev]:.2f} | "
          f"{total['this'] / total[args.rev]:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
