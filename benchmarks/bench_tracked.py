"""Warm time of the default (tracked) method per pair, everything included (loading the two files, Dijkstra, the
hypotheses, the dense map), against the paper's method and pyFM's ZoomOut on the same pairs, in the same process.

    python benchmarks/bench_tracked.py

Kernels are compiled first on another pair of the same size (warm); each pair is then timed from its files.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

import isojax

DATA = Path(os.environ.get("ISOJAX_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
GROUPS = {
    "FAUST 5K": (DATA / "faust_5k_bcicp" / "vtx_5k", "tr_reg_{:03d}.off", (10, 11), [(0, 1), (2, 3), (4, 5)]),
    "jump 16K": (DATA / "jump", "{}.obj", (120, 200), [(1, 40), (1, 80), (40, 160)]),
}


def timed(f):
    t = time.perf_counter()
    out = f()
    return time.perf_counter() - t, out


def main() -> int:
    if not DATA.is_dir():
        print(f"{DATA} not found: this benchmark needs the shared data set", file=sys.stderr)
        return 2
    from isojax.eval.peers import run_peer

    print("| pair | vertices | default (s) | paper (s) | ZoomOut +orient (s) | default / paper | default / ZoomOut |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for label, (folder, pattern, warm, pairs) in GROUPS.items():
        a, b = (folder / pattern.format(i) for i in warm)
        isojax.match(a, b)
        isojax.match(a, b, isojax.MatchConfig.paper())
        totals = []
        for i, j in pairs:
            a, b = (folder / pattern.format(k) for k in (i, j))
            t_def, r = timed(lambda a=a, b=b: isojax.match(a, b))
            t_pap, _ = timed(lambda a=a, b=b: isojax.match(a, b, isojax.MatchConfig.paper()))
            ms, mt = isojax.load_mesh(a), isojax.load_mesh(b)
            geo_t = isojax.MeshGeodesics(mt)
            bs = isojax.sample_bases(isojax.MeshGeodesics(ms), 0.1, seed=0).base_idx
            bt = isojax.sample_bases(geo_t, 0.1, seed=1).base_idx
            rows = geo_t.normalized_rows(bt)
            t_zo, _ = timed(lambda ms=ms, mt=mt, bs=bs, bt=bt, rows=rows: run_peer(
                "zoomout-orient", mesh_src=ms, mesh_tgt=mt, base_idx_src=bs, base_idx_tgt=bt, tgt_rows=rows))
            totals.append((t_def, t_pap, t_zo))
            print(f"| {label}: {a.name} -> {b.name} | {ms.n_vertices:,} | {t_def:.2f} | {t_pap:.2f} | {t_zo:.2f} | "
                  f"{t_def / t_pap:.1f}x | {t_def / t_zo:.2f}x |", flush=True)
        d, p, z = np.median(np.array(totals), axis=0)
        print(f"| {label}: median | | {d:.2f} | {p:.2f} | {z:.2f} | {d / p:.1f}x | {d / z:.2f}x |")
        stages = {k: round(v, 2) for k, v in r.timings.items() if v >= 0.05}
        print(f"|   (last default run's stages: {stages}) | | | | | | |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
