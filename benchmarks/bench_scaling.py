"""How isojax and the NumPy baseline scale with mesh size and number of bases.

Pairs of increasing size: shared meshes (dance_geomvideo 7K, vlasic_crane 10K, jump 16K, tosca_hires cat 28K) and
the jump pair (frames 1 and 80) subdivided once (63K) and twice (253K) with ``trimesh.remesh.subdivide``, which keeps
one face array for both poses. For each cell (pair, N bases):

* the radius is calibrated once on the source (`isojax.bases_for_count`, outside every timer) and then passed
  directly, so isojax and the baseline run with the same radius and sampling rule (their own random draws: base
  counts n, m differ a little);
* isojax warm, in this process: one compiling call, then the median of ``--repeats`` end-to-end runs from the files
  (``isojax.match(path_a, path_b)``), per stage;
* the baseline in this process, end to end from the files, and its "after Dijkstra" part (embedding, sign flips,
  assignment, greedy; isojax's after-Dijkstra adds its separate measures stage);
* cold: a fresh process each for isojax and the baseline, its wall time and peak memory (VmHWM), under an
  address-space cap so that a run out of memory fails with MemoryError (reported in the table) instead of being
  killed.

A full Dijkstra row costs about 2.2 ms at 16K vertices and 55-75 ms at 200-250K (scipy, one core), and a cell runs
about 2N rows nine times (cold and warm, both methods), so the default grid (about 5 minutes on the 2-core development
machine) leaves the expensive cells to ``--full`` (about an hour) and lists them; ``--dry-run`` prints the estimates.

    python benchmarks/bench_scaling.py [--full] [--pairs jump cat ...] [--n 50 200 ...] [--repeats 3]
"""

from __future__ import annotations

import argparse
import itertools
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

# name -> (source, target) files in the shared data set, or (base pair, subdivision levels)
PAIRS = {
    "dance": ("dance_geomvideo/1.obj", "dance_geomvideo/100.obj"),
    "crane": ("vlasic_crane/mesh_0000.obj", "vlasic_crane/mesh_0080.obj"),
    "jump": ("jump/1.obj", "jump/80.obj"),
    "cat": ("tosca_hires/cat0.off", "tosca_hires/cat1.off"),
    "jump_x1": ("jump", 1),
    "jump_x2": ("jump", 2),
}
VERTICES = {"dance": 7061, "crane": 10002, "jump": 15830, "cat": 27894, "jump_x1": 63320, "jump_x2": 253280}
N_BASES = (50, 200, 1000, 2000)
DEFAULT_GRID = [
    ("dance", 50),
    ("crane", 50),
    ("jump", 50),
    ("jump", 200),
    ("jump", 1000),
    ("cat", 50),
    ("jump_x1", 50),
    ("jump_x2", 50),
]


def dijkstra_row_s(nv: int) -> float:
    """Seconds per full Dijkstra row, fitted to 2.2 ms at 15,830 vertices and 55 ms at 200K (this machine)."""
    return 2.2e-3 * (nv / 15830) ** 1.27


def cell_estimate_s(pair: str, n: int, args) -> float:
    """Dijkstra seconds of a cell: 2N base rows plus about 10 for the diameter and sampling, in every run."""
    runs = (0 if args.no_cold else 2) + 1 + args.repeats + args.baseline_repeats
    return runs * (2 * n + 10) * dijkstra_row_s(VERTICES[pair])


# ----------------------------------------------------------------------------------------------------------------------
# meshes
# ----------------------------------------------------------------------------------------------------------------------
def _write_obj(path: Path, V, F) -> None:
    """Plain ``v`` / ``f`` lines, as the shared OBJ files have (trimesh reads OBJ much faster than OFF)."""
    import numpy as np

    tmp = path.with_suffix(".tmp")
    with open(tmp, "w") as f:
        np.savetxt(f, V, fmt="v %.12g %.12g %.12g")
        np.savetxt(f, np.asarray(F) + 1, fmt="f %d %d %d")
    tmp.replace(path)


def pair_files(name: str, cache: Path) -> tuple[Path, Path]:
    """The two files of a pair; subdivided pairs are made once and kept in ``cache``."""
    a, b = PAIRS[name]
    if isinstance(b, str):
        return C.DATA / a, C.DATA / b
    src, tgt = pair_files(a, cache)
    out = (cache / f"{name}_{src.stem}.obj", cache / f"{name}_{tgt.stem}.obj")
    if all(p.is_file() for p in out):
        return out
    import numpy as np
    import trimesh

    cache.mkdir(parents=True, exist_ok=True)
    meshes = [trimesh.load(str(p), process=False) for p in (src, tgt)]
    VF = []
    for m in meshes:
        V, F = np.asarray(m.vertices), np.asarray(m.faces)
        for _ in range(b):
            V, F = trimesh.remesh.subdivide(V, F)
        VF.append((V, F))
    if not np.array_equal(VF[0][1], VF[1][1]):
        sys.exit(f"{name}: subdivision gave different face arrays for the two poses")
    for (V, F), p in zip(VF, out, strict=True):
        _write_obj(p, V, F)
    print(f"wrote {out[0]} and {out[1]} ({len(VF[0][0])} vertices, {len(VF[0][1])} faces)", flush=True)
    return out


def calibrate_radius(src: Path, n: int, sampling: str, seed: int) -> float:
    import isojax
    from isojax.geometry.sampling import bases_for_count

    cfg = isojax.MatchConfig.paper()
    b = bases_for_count(C.fresh_geodesics(src), n, rule=sampling, seed=seed, min_bases=cfg.k + 1)
    return float(b.radius)


# ----------------------------------------------------------------------------------------------------------------------
# one cell
# ----------------------------------------------------------------------------------------------------------------------
# Short column names of isojax's stages; a stage not listed keeps its own name (the columns follow the stages that
# `MatchResult.timings` reports, so a pipeline that splits or fuses stages still gets a well-formed table).
STAGE_SHORT = {
    "load": "load",
    "diameter": "diam.",
    "sampling": "sampl.",
    "base_geodesics": "Dijkstra rows",
    "embedding": "emb.",
    "sign_flips": "sign flips",
    "spectral": "spectral",
    "assignment": "assign.",
    "greedy": "greedy",
    "measures": "meas.",
    "orientation": "orient.",
}


def run_cell(pair: str, n_goal: int, args) -> dict:
    """Measure one cell; returns the raw figures (`table` turns them into a row)."""
    import isojax

    src, tgt = pair_files(pair, args.cache_dir)
    r = calibrate_radius(src, n_goal, args.sampling, args.seed)
    config = isojax.MatchConfig.paper(radius=r, sampling=args.sampling, seed=args.seed)
    print(f"\n== {pair} ({VERTICES[pair]} V), N = {n_goal}: r = {r:.5g} ==", flush=True)
    notes = []
    cold = bcold = None
    if not args.no_cold:
        cold = C.cold_isojax(src, tgt, config, mem_cap_gb=args.mem_cap_gb)
        print(C.describe_cold("isojax", cold), flush=True)
        bcold = C.cold_baseline(src, tgt, radius=r, sampling=args.sampling, seed=args.seed, mem_cap_gb=args.mem_cap_gb)
        print(C.describe_cold("baseline", bcold), flush=True)
        if "error" in cold:
            notes.append(f"isojax failed: {C.error_text(cold)}")
        if "error" in bcold:
            notes.append(f"baseline failed: {C.error_text(bcold)}")
    iso = None
    if cold is None or "error" not in cold:
        iso, err = C.attempt(C.isojax_warm, src, tgt, config, repeats=args.repeats, prepared=False)
        if err:
            notes.append(f"isojax warm runs failed: {C.error_text(err)}")
            print(f"isojax warm runs FAILED: {C.error_text(err)}", flush=True)
        else:
            print(
                f"isojax warm: {iso['n']} / {iso['m']} bases, end to end {iso['e2e']:.3f} s, after Dijkstra "
                f"{iso['after']:.3f} s (median of {iso['runs']}); compiling call {iso['first']:.2f} s; XLA compiles "
                f"in warm runs: {C.summarize_compiles(iso['compiles_warm'])}",
                flush=True,
            )
            print("  stages: " + ", ".join(f"{k} {v:.3f}" for k, v in iso["stages"].items()), flush=True)
            if iso["compiles_warm"]:
                notes.append(f"{len(iso['compiles_warm'])} XLA compiles in warm runs")
    else:
        print("isojax warm runs skipped: the cold process failed", flush=True)
    base = None
    if bcold is None or "error" not in bcold:
        base, err = C.attempt(
            C.baseline_warm, src, tgt, radius=r, sampling=args.sampling, seed=args.seed, repeats=args.baseline_repeats
        )
        if err:
            notes.append(f"baseline runs failed: {C.error_text(err)}")
            print(f"baseline runs FAILED: {C.error_text(err)}", flush=True)
        else:
            print(
                f"baseline: {base['n']} / {base['m']} bases, end to end {base['e2e']:.3f} s, after Dijkstra "
                f"{base['after']:.3f} s (median of {base['runs']})",
                flush=True,
            )
            print("  steps: " + ", ".join(f"{k} {v:.3f}" for k, v in base["steps"].items()), flush=True)
    return dict(pair=pair, n_goal=n_goal, r=r, iso=iso, base=base, cold=cold, bcold=bcold, notes=notes)


def table(cells: list[dict]) -> str:
    stages = C.stage_names(*(c["iso"]["stages"] for c in cells if c["iso"]))
    header = (
        ["pair", "V", "N", "r", "isojax n / m", "baseline n / m"]
        + [f"{STAGE_SHORT.get(s, s)} [s]" for s in stages]
        + [
            "isojax e2e warm [s]",
            "isojax after-Dijkstra [s]",
            "baseline Dijkstra rows [s]",
            "baseline e2e [s]",
            "baseline after-Dijkstra [s]",
            "e2e ratio",
            "after-Dijkstra ratio",
            "isojax cold: import / first match / wall [s]",
            "baseline cold wall [s]",
            "isojax peak [MiB]",
            "baseline peak [MiB]",
            "note",
        ]
    )
    rows = []
    for c in cells:
        iso, base, cold, bcold = c["iso"], c["base"], c["cold"], c["bcold"]

        def get(d, key):
            return d.get(key) if d is not None and "error" not in d else None

        row = [
            c["pair"],
            str(VERTICES[c["pair"]]),
            str(c["n_goal"]),
            f"{c['r']:.4g}",
            f"{iso['n']} / {iso['m']}" if iso else C.DASH,
            f"{base['n']} / {base['m']}" if base else C.DASH,
        ]
        row += [C.fmt_s(iso["stages"].get(s)) if iso else C.DASH for s in stages]
        row += [
            C.fmt_s(get(iso, "e2e")),
            C.fmt_s(get(iso, "after")),
            C.fmt_s(base["steps"]["base_rows"] if base else None),
            C.fmt_s(get(base, "e2e")),
            C.fmt_s(get(base, "after")),
            C.fmt_ratio(get(base, "e2e"), get(iso, "e2e")),
            C.fmt_ratio(get(base, "after"), get(iso, "after")),
        ]
        if cold is None:
            row += [C.DASH] * 4
        else:
            # a failed cold process still reports its import time and its peak memory up to the failure
            row.append(
                " / ".join(C.fmt_s(x) for x in (cold.get("import_s"), get(cold, "match_s"), get(cold, "wall_s")))
            )
            row.append(C.fmt_s(get(bcold, "wall_s")))
            row += [C.fmt_mib(cold.get("peak_mib")), C.fmt_mib(bcold.get("peak_mib"))]
        row.append("; ".join(c["notes"]))
        rows.append(row)
    return C.markdown_table(header, rows, align=["l"] + ["r"] * (len(header) - 2) + ["l"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help=f"every pair x N in {N_BASES} that fits --max-cell-s")
    ap.add_argument("--pairs", nargs="+", choices=list(PAIRS), help="these pairs (with --n: exactly this grid)")
    ap.add_argument("--n", type=int, nargs="+", help=f"these numbers of bases (default {N_BASES})")
    ap.add_argument(
        "--max-cell-s",
        type=float,
        default=900.0,
        help="skip cells whose estimated Dijkstra time (all runs of the cell) exceeds this (--full, --pairs, --n)",
    )
    ap.add_argument("--sampling", choices=("random", "lowest"), default="random")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3, help="isojax warm runs (median reported)")
    ap.add_argument("--baseline-repeats", type=int, default=3, help="baseline runs in this process (median)")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold processes (and the peak memory)")
    ap.add_argument(
        "--mem-cap-gb",
        type=float,
        default=C.default_mem_cap_gb(),
        help="address-space cap of the cold processes (default: 3/4 of RAM); 0 for none",
    )
    ap.add_argument(
        "--cache-dir",
        type=Path,
        default=Path(tempfile.gettempdir()) / "isojax_bench_meshes",
        help="where the subdivided meshes are written (once)",
    )
    ap.add_argument(
        "--dry-run", action="store_true", help="print the grid, the skipped cells and estimates; run nothing"
    )
    args = ap.parse_args(argv)

    everything = list(itertools.product(PAIRS, N_BASES))
    skipped = []
    if args.full or args.pairs or args.n:
        grid = list(itertools.product(args.pairs or list(PAIRS), args.n or N_BASES))
        keep = []
        for pair, n in grid:
            est = cell_estimate_s(pair, n, args)
            if est > args.max_cell_s:
                skipped.append(
                    (
                        pair,
                        n,
                        f"estimated {est:.0f} s of Dijkstra rows for the cell ({2 * n + 10} rows "
                        f"per run at {1e3 * dijkstra_row_s(VERTICES[pair]):.1f} ms) exceeds "
                        f"--max-cell-s {args.max_cell_s:g}",
                    )
                )
            else:
                keep.append((pair, n))
        grid = keep
    else:
        grid = DEFAULT_GRID
        for pair, n in everything:
            if (pair, n) not in grid:
                est = cell_estimate_s(pair, n, args)
                why = "not in the default grid (run with --full)"
                if est > args.max_cell_s:
                    why = (
                        f"too slow even for --full: estimated {est:.0f} s of Dijkstra rows "
                        f"(> --max-cell-s {args.max_cell_s:g})"
                    )
                skipped.append((pair, n, why))
    for pair in dict.fromkeys(p for p, _ in grid):
        a, b = PAIRS[pair]
        if isinstance(b, str):
            C.require_data(C.DATA / a, C.DATA / b)
        else:
            C.require_data(*(C.DATA / f for f in PAIRS[a]))

    print(C.machine_line())
    est_total = sum(cell_estimate_s(p, n, args) for p, n in grid)
    print(
        f"{len(grid)} cells: {', '.join(f'{p}:{n}' for p, n in grid)} (about {est_total:.0f} s of Dijkstra rows, "
        "plus JIT compilation, imports and the stages after Dijkstra)"
    )
    if args.dry_run:
        for pair, n in grid:
            print(
                f"- {pair} ({VERTICES[pair]} V), N = {n}: about {cell_estimate_s(pair, n, args):.0f} s of Dijkstra rows"
            )
        for pair, n, why in skipped:
            print(f"- skipped {pair} ({VERTICES[pair]} V), N = {n}: {why}")
        return 0
    load0 = C.load_average()
    cells = [run_cell(pair, n, args) for pair, n in grid]
    print("\n" + table(cells))
    if skipped:
        print("\nCells not run:")
        for pair, n, why in skipped:
            print(f"- {pair} ({VERTICES[pair]} V), N = {n}: {why}")
    print(
        f"\nV: vertices per shape. N: requested bases; r: the radius that gives about N bases on the source "
        f"(calibrated once, then used by both methods). Stage columns: isojax warm, median of {args.repeats} "
        f"end-to-end runs from the files after a compiling call (load = file read, validation, edge graph). "
        f"Baseline: median of {args.baseline_repeats} runs, end to end from the files. after-Dijkstra: embedding + "
        "sign flips + assignment + greedy (+ measures for isojax). Ratios: baseline / isojax (above 1: isojax "
        "faster). Cold: fresh processes, no persistent compilation cache; peak = VmHWM of the cold process (peak "
        f"RSS). Cold processes run under an address-space cap of {args.mem_cap_gb:g} GiB."
    )
    print(f"Load average {load0:.2f} at the start, {C.load_average():.2f} at the end ({C.machine_line()}).")
    print(f"Command: `{C.command_line()}`")
    return 0


if __name__ == "__main__":
    sys.exit(main())
