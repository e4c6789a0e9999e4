"""match_many: batched JAX-stage throughput, FAUST all ordered pairs end to end, and one pair against match.

1. JAX stages only (geodesics, bases and padded distances prepared beforehand), pairs/s at about n = 50, 100, 200
   bases (``n_bases``) for batches of 1, 8, 64 and 512 pairs, through `isojax.paper.engine.stage_batch` (what match_many
   runs per chunk: vmapped spectral_stage, the scipy Hungarian looped, vmapped refine_stage), against, on the same
   cached shapes and pairs, a loop of `match`'s own JAX stages (`isojax.paper.method.stages` per pair) and a
   loop of whole `isojax.match` calls. Warm: one compiling run first; the median of ``--repeats``.
2. End to end: all ordered pairs of distinct shapes of ../shared/data/faust_5k_bcicp (20 shapes, 380 pairs), from
   the files, geodesics included, each in a fresh process: with an empty geodesic cache, then from that cache, then
   from it with JAX's persistent compilation cache warm too; peak memory (VmHWM) of each process.
3. One pair, warm, cached shapes: ``match_many([pair])`` against ``match(pair)``.
4. ``--tracked``: the default (tracked) method end to end on the ordered pairs of the first ``--shapes`` FAUST shapes
   (all 20: 380 pairs), each run in a fresh process from the files: pair by pair in one process (``workers=0``),
   then over ``--workers`` processes (one core each, `isojax._many_worker`), then again from the geodesic cache
   (spectra included) and a warm compilation cache; each run's dense maps are compared with the first's.

Timings on a shared machine are noisy; compare the ratios, measured in one process (or back to back).

    python benchmarks/bench_many.py [--n 50 100 200] [--batches 1 8 64 512] [--repeats 3] [--skip-e2e]
    python benchmarks/bench_many.py --tracked [--shapes 20] [--workers 2] [--no-serial]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

FAUST = C.DATA / "faust_5k_bcicp" / "vtx_5k"


def faust_paths() -> list[Path]:
    paths = sorted(FAUST.glob("tr_reg_0*.off"))
    if len(paths) != 20:
        sys.exit(f"need the 20 FAUST shapes in {FAUST} (set ISOJAX_DATA)")
    return paths


def throughput(n_bases: int, batches, repeats: int) -> list[list[str]]:
    import jax

    import isojax
    from isojax.geometry.shapes import ShapeBook
    from isojax.paper import method
    from isojax.paper.engine import padded_items, stage_batch
    from isojax.stages.batch import pad_pair

    config = isojax.MatchConfig.paper(n_bases=n_bases)
    geos = [isojax.MeshGeodesics(isojax.load_mesh(str(p))) for p in faust_paths()]
    ordered = [(a, b) for a in geos for b in geos if a is not b]
    book = ShapeBook(ordered, config, 0, None)  # diameters, bases and rows of every shape, once
    ready, failed = book.pair_inputs()
    assert not failed
    devices = tuple(jax.local_devices())
    rows = []
    for B in batches:
        items = [ready[j % len(ready)] for j in range(B)]
        groups: dict = {}  # by bucket, as match_many groups them
        for x in items:
            groups.setdefault(isojax.stages.batch.bucket_size(max(x[3].n, x[4].n)), []).append(x)
        chunks = [(padded_items(g, P, config)[1], [x[3].radius for x in g]) for P, g in groups.items()]
        P = "/".join(str(P) for P in sorted(groups))

        def batched(chunks=chunks):
            for padded, radii in chunks:
                stage_batch(padded, radii, config, devices)

        batched()  # compile
        t_batch = []
        for _ in range(repeats):
            t = C.now()
            batched()
            t_batch.append(C.now() - t)
        # The loop of match's own JAX stages on the same pairs (each at its own bucket, as match pads it).
        singles = [pad_pair(x[1].pairwise(x[3].base_idx), x[2].pairwise(x[4].base_idx)) for x in items]
        loop_items = list(zip(items, singles, strict=True))[: min(B, 64)]

        def jax_loop(loop_items=loop_items):
            for x, pp in loop_items:
                method.stages(pp, None, x[3].radius, config)

        jax_loop()
        t_loop = []
        for _ in range(repeats):
            t = C.now()
            jax_loop()
            t_loop.append((C.now() - t) / len(loop_items))
        whole = [(x[1], x[2]) for x, _ in loop_items[:16]]
        isojax.match(*whole[0], config)
        t = C.now()
        for a, b in whole:
            isojax.match(a, b, config)
        t_match = (C.now() - t) / len(whole)
        tb = C.median(t_batch)
        rate = B / tb
        rows.append([f"{n_bases}", P, f"{B}", f"{rate:.0f}", f"{1 / C.median(t_loop):.0f}", f"{1 / t_match:.0f}",
                     C.fmt_ratio(rate, 1 / C.median(t_loop)), C.fmt_ratio(rate, 1 / t_match)])
        print("  " + " | ".join(rows[-1]), flush=True)
    return rows


_E2E = r"""
import json, os, sys, time, resource
t0 = time.perf_counter()
import isojax
args = json.loads(sys.argv[1])
pairs = [(a, b) for a in args["paths"] for b in args["paths"] if a != b]
if args["compile_cache"]:
    import jax
    jax.config.update("jax_compilation_cache_dir", args["compile_cache"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
t1 = time.perf_counter()
config = isojax.MatchConfig() if args.get("tracked") else isojax.MatchConfig.paper()
res = isojax.match_many(pairs, config, cache_dir=args["cache"], workers=args["workers"], progress=False,
                        errors="return")
t2 = time.perf_counter()
if args.get("maps"):
    import numpy as np
    np.savez(args["maps"], *[r.dense_map if isinstance(r, isojax.MatchResult) else np.zeros(0) for r in res])
bad = sum(not isinstance(r, isojax.MatchResult) for r in res)
tm = {}
for r in res:
    for k, v in r.timings.items():
        tm[k] = tm.get(k, 0.0) + v
with open("/proc/self/status") as f:
    peak = int(next(ln for ln in f if ln.startswith("VmHWM")).split()[1])
print("@@RESULT " + json.dumps(dict(import_s=t1 - t0, match_many_s=t2 - t1, pairs=len(res), failed=bad,
                                    stages=tm, peak_mib=peak / 1024)))
"""


def e2e(cache: str, workers, compile_cache: str | None, *, shapes: int = 20, tracked: bool = False,
        maps: str | None = None) -> dict:
    env = dict(os.environ)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    args = dict(paths=[str(p) for p in faust_paths()[:shapes]], cache=cache, workers=workers,
                compile_cache=compile_cache, tracked=tracked, maps=maps)
    t = C.now()
    p = subprocess.run([sys.executable, "-c", _E2E, json.dumps(args)], capture_output=True, text=True, env=env,
                       cwd=str(C.REPO), timeout=1800)
    wall = C.now() - t
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("@@RESULT ")]
    if not line:
        return {"error": (p.stderr.strip().splitlines() or ["no output"])[-1], "wall_s": wall}
    out = json.loads(line[-1][len("@@RESULT "):])
    out["wall_s"] = wall
    return out


def one_pair(repeats: int = 20) -> tuple[float, float]:
    import isojax

    a, b = (isojax.MeshGeodesics(isojax.load_mesh(str(p))) for p in faust_paths()[:2])
    cfg = isojax.MatchConfig.paper()  # the batched path is the paper's stages
    isojax.match(a, b, cfg)
    isojax.match_many([(a, b)], cfg)
    t_one, t_many = [], []
    for _ in range(repeats):  # interleaved, so load changes hit both alike
        t = C.now()
        isojax.match(a, b, cfg)
        t_one.append(C.now() - t)
        t = C.now()
        isojax.match_many([(a, b)], cfg)
        t_many.append(C.now() - t)
    return C.median(t_one), C.median(t_many)


def tracked_e2e(shapes: int, workers: int, serial: bool = True) -> None:
    """Section 4: the default method over the ordered pairs of the first ``shapes`` FAUST shapes, fresh processes."""
    import numpy as np

    n = shapes * (shapes - 1)
    print(f"## End to end, the default (tracked) method: FAUST 5k, the {n} ordered pairs of the first {shapes} shapes, "
          "fresh processes\n", flush=True)
    rows, first = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for label, cache, w, cc in [
            ("pair by pair (workers=0), empty geodesic cache", "g0", 0, None),
            (f"workers={workers}, empty geodesic cache", "g1", workers, None),
            (f"workers={workers}, from the geodesic cache, filling a compile cache", "g1", workers, "cc"),
            (f"workers={workers}, from both caches", "g1", workers, "cc"),
        ][0 if serial else 1:]:
            out = os.path.join(tmp, f"maps{len(rows)}.npz")
            r = e2e(os.path.join(tmp, cache), w, None if cc is None else os.path.join(tmp, cc), shapes=shapes,
                    tracked=True, maps=out)
            if "error" in r:
                rows.append([label, "FAILED: " + r["error"][:80]] + [C.DASH] * 6)
            else:
                maps = np.load(out)
                maps = [maps[k] for k in sorted(maps.files, key=lambda k: int(k.split("_")[1]))]
                first = maps if first is None else first
                same = sum(np.array_equal(a, b) for a, b in zip(first, maps, strict=True))
                rows.append([label, C.fmt_s(r["wall_s"]), C.fmt_s(r["match_many_s"]),
                             f"{r['match_many_s'] / r['pairs']:.2f}", C.fmt_s(r["stages"].get("shapes", 0.0)),
                             f"{r['pairs'] - r['failed']}/{r['pairs']}", f"{same}/{len(maps)}",
                             C.fmt_mib(r["peak_mib"])])
            print("  " + " | ".join(rows[-1]), flush=True)
    print()
    print(C.markdown_table(["run", "wall s", "match_many s", "s/pair", "shapes s", "pairs",
                            "maps as the first run's", "peak MiB (parent)"], rows))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, nargs="+", default=[50, 100, 200])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 8, 64, 512])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-e2e", action="store_true")
    ap.add_argument("--skip-throughput", action="store_true")
    ap.add_argument("--tracked", action="store_true", help="section 4 only: the default method end to end")
    ap.add_argument("--shapes", type=int, default=20, help="with --tracked: the first N FAUST shapes (N(N-1) pairs)")
    ap.add_argument("--workers", type=int, default=2, help="with --tracked: worker processes")
    ap.add_argument("--no-serial", action="store_true", help="with --tracked: skip the pair-by-pair run")
    a = ap.parse_args()
    print(f"# {C.command_line()}\n# {C.machine_line()}\n")
    if a.tracked:
        tracked_e2e(a.shapes, a.workers, serial=not a.no_serial)
        return
    if not a.skip_throughput:
        print("## JAX stages only, warm (geodesics cached); pairs/s\n")
        print("A batch's pairs are grouped by padded size (one stage_batch call per size, as match_many does).\n",
              flush=True)
        rows = []
        for n in a.n:
            rows += throughput(n, a.batches, a.repeats)
        print()
        print(C.markdown_table(["n bases", "padded", "batch", "match_many stages", "loop: match's stages",
                                "loop: whole match", "vs stage loop", "vs match loop"], rows))
        print()
    t_one, t_many = one_pair()
    print(f"## One pair, warm, cached shapes (tr_reg_000 -> tr_reg_001)\n\nmatch {t_one * 1e3:.1f} ms, "
          f"match_many([pair]) {t_many * 1e3:.1f} ms: ratio {t_many / t_one:.2f}\n", flush=True)
    if a.skip_e2e:
        return
    print("## End to end: FAUST 5k, all 380 ordered pairs of distinct shapes, fresh processes\n", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, cache, workers, cc in [
            ("empty geodesic cache, no compile cache", "g1", None, None),
            ("empty geodesic cache, workers=2", "g2", 2, None),
            ("from the geodesic cache", "g1", None, None),
            ("from the geodesic cache, filling a compile cache", "g1", None, "cc"),
            ("from both caches", "g1", None, "cc"),
        ]:
            r = e2e(os.path.join(tmp, cache), workers, None if cc is None else os.path.join(tmp, cc))
            if "error" in r:
                rows.append([label, "FAILED: " + r["error"][:80]] + [C.DASH] * 4)
            else:
                st = r["stages"]
                rows.append([label, C.fmt_s(r["wall_s"]), C.fmt_s(r["import_s"]), C.fmt_s(r["match_many_s"]),
                             C.fmt_s(st.get("shapes", 0.0)), C.fmt_s(st.get("compile", 0.0)),
                             C.fmt_s(st.get("orientation", 0.0)), f"{r['pairs'] - r['failed']}/{r['pairs']}",
                             C.fmt_mib(r["peak_mib"])])
            print("  " + " | ".join(rows[-1]), flush=True)
    print()
    print(C.markdown_table(["run", "wall s", "import s", "match_many s", "shapes s", "compile s", "orientation s",
                            "pairs", "peak MiB"], rows))


if __name__ == "__main__":
    main()
