"""Warm time of the default (tracked) method per pair, everything included (loading the two files, Dijkstra, the
hypotheses, the dense map), against the paper's method and pyFM's ZoomOut on the same pairs, in the same process.

    python benchmarks/bench_tracked.py [--config '{"choice_stage": "trilateration"}'] [--no-zoomout] [--faust 12]

Every pair is first matched once by both methods (every kernel compiled, so "warm" means warm), and the seconds that
first pass spent compiling are printed; then each pair is timed from its files (fresh geodesics: no Dijkstra row
reused). Medians per group (12 FAUST 5K pairs, 3 jump 16K pairs), the default method's median per stage, and the
peak resident memory of this process and of its helper process (`isojax.geometry.helper`) at the end.
``--config``: TrackedOptions for the default method as JSON (to time a variant beside the same paper runs).
``--against``: a second variant's TrackedOptions, timed right after the first on each pair (before/after in one run:
``--against '{"winner_reference": null}'``); ``--faust 0`` times the jump pairs only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

import isojax

DATA = Path(os.environ.get("ISOJAX_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
FAUST_PAIRS = [(0, 1), (2, 3), (4, 5), (6, 7), (8, 9), (10, 11), (12, 13), (14, 15), (16, 17), (18, 19), (1, 2),
               (3, 4)]
GROUPS = {
    "FAUST 5K": (DATA / "faust_5k_bcicp" / "vtx_5k", "tr_reg_{:03d}.off", FAUST_PAIRS),
    "jump 16K": (DATA / "jump", "{}.obj", [(1, 40), (1, 80), (40, 160)]),
}


def timed(f):
    t = time.perf_counter()
    out = f()
    return time.perf_counter() - t, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="{}", help="TrackedOptions of the default method, as JSON")
    ap.add_argument("--no-zoomout", action="store_true", help="leave pyFM's ZoomOut out")
    ap.add_argument("--faust", type=int, default=len(FAUST_PAIRS), help="how many FAUST pairs (default 12)")
    ap.add_argument("--against", default=None, help="TrackedOptions of a second default-method variant (JSON), timed "
                    "on the same pairs right after the first: its seconds and the ratio are printed beside")
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        print(f"{DATA} not found: this benchmark needs the shared data set", file=sys.stderr)
        return 2
    from isojax.eval.peers import run_peer

    default, paper = isojax.MatchConfig(tracked=json.loads(args.config)), isojax.MatchConfig.paper()
    against = None if args.against is None else isojax.MatchConfig(tracked=json.loads(args.against))
    print(f"default method: tracked={json.dumps(json.loads(args.config))}"
          + ("" if against is None else f"; against: tracked={json.dumps(json.loads(args.against))}"))
    extra = ("", "") if against is None else (" against (s) | default / against |", "---:|---:|")
    print(f"| pair | vertices | default (s) | paper (s) | ZoomOut +orient (s) | default / paper | default / ZoomOut |"
          f"{extra[0]}")
    print(f"|---|---:|---:|---:|---:|---:|---:|{extra[1]}")
    for label, (folder, pattern, pairs) in GROUPS.items():
        pairs = pairs[: args.faust] if label.startswith("FAUST") else pairs
        if not pairs:
            continue
        paths = [tuple(folder / pattern.format(k) for k in p) for p in pairs]
        configs = (default, paper) if against is None else (default, paper, against)
        compiled = sum(isojax.match(a, b, c).timings.get("compile", 0.0) for a, b in paths for c in configs)
        totals, stages, versus = [], {}, []
        for a, b in paths:
            t_def, r = timed(lambda a=a, b=b: isojax.match(a, b, default))
            if against is not None:
                versus.append(timed(lambda a=a, b=b: isojax.match(a, b, against))[0])
            t_pap, _ = timed(lambda a=a, b=b: isojax.match(a, b, paper))
            for k, v in r.timings.items():
                stages.setdefault(k, []).append(v)
            t_zo = float("nan")
            if not args.no_zoomout:
                ms, mt = isojax.load_mesh(a), isojax.load_mesh(b)
                geo_t = isojax.MeshGeodesics(mt)
                bs = isojax.sample_bases(isojax.MeshGeodesics(ms), 0.1, seed=0).base_idx
                bt = isojax.sample_bases(geo_t, 0.1, seed=1).base_idx
                rows = geo_t.normalized_rows(bt)
                t_zo, _ = timed(lambda ms=ms, mt=mt, bs=bs, bt=bt, rows=rows: run_peer(
                    "zoomout-orient", mesh_src=ms, mesh_tgt=mt, base_idx_src=bs, base_idx_tgt=bt, tgt_rows=rows))
            totals.append((t_def, t_pap, t_zo))
            vs = "" if against is None else f" {versus[-1]:.2f} | {t_def / versus[-1]:.2f}x |"
            print(f"| {label}: {a.name} -> {b.name} | {r.dense_map.shape[0]:,} | {t_def:.2f} | {t_pap:.2f} | "
                  f"{t_zo:.2f} | {t_def / t_pap:.1f}x | {t_def / t_zo:.2f}x |{vs}", flush=True)
        d, p, z = np.median(np.array(totals), axis=0)
        vs = "" if against is None else f" {np.median(versus):.2f} | {d / np.median(versus):.2f}x |"
        print(f"| {label}: median of {len(paths)} | | {d:.2f} | {p:.2f} | {z:.2f} | {d / p:.1f}x | {d / z:.2f}x |{vs}")
        med = {k: round(float(np.median(v)), 3) for k, v in stages.items() if np.median(v) >= 0.01}
        print(f"|   default method's median stages: {med}; the first pass compiled {compiled:.1f} s | | | | | | |",
              flush=True)
    print(f"\npeak resident memory (VmHWM after every pair above, the 16K pairs last): this process {_peak_mib()} MiB, "
          f"its helper process {_peak_mib(_helper_pid())} MiB")
    return 0


def _helper_pid() -> int | None:
    from isojax.geometry import helper

    h = helper._HELPER
    return None if h is None or not h.alive else h.proc.pid


def _peak_mib(pid: int | str | None = "self") -> str:
    """A process's peak resident set (Linux /proc VmHWM), in MiB; "-" where unknown."""
    try:
        for line in open(f"/proc/{pid}/status") if pid is not None else ():
            if line.startswith("VmHWM:"):
                return f"{int(line.split()[1]) / 1024:.0f}"
    except OSError:
        pass
    return "-"


if __name__ == "__main__":
    sys.exit(main())
