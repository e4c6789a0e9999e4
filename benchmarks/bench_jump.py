"""isojax against the NumPy baseline on one real pair, stage by stage: jump/1.obj vs jump/80.obj (15,830 vertices).

For each patch radius r (default 0.1: about 35-45 bases; 0.03: several hundred) and sampling rule (default random):

* warm: in this process, after one compiling call; median of ``--repeats`` runs, per stage, end to end from the files
  (``isojax.match(path_a, path_b)``) and on prepared `MeshGeodesics` (file reading, validation, edge graph left out);
* cold: a fresh process that imports isojax and runs one match from the files (import, first match, process wall);
* peak memory: peak RSS (VmHWM) of that cold process, and of a cold process running the baseline;
* the baseline (``benchmarks/baseline_numpy.py``) in this process on the same files, r and sampling rule, its steps
  mapped onto isojax's stages, whatever they currently are (`STAGE_MAP`: its ``graph`` step plus the file read <->
  ``load``; ``base_rows`` <-> ``base_geodesics``; embedding + sign flips <-> ``spectral``; its greedy step includes
  D_iso, as isojax's fused ``greedy`` stage includes the measures; ``orientation`` has no baseline step).

Ratios are baseline / isojax (above 1: isojax is faster). "after Dijkstra" is embedding + sign flips + assignment +
greedy + measures, the part JAX runs. Targets are printed beside the figures, never asserted.

    python benchmarks/bench_jump.py [--radius 0.1 0.03] [--sampling random lowest] [--repeats 3] [--no-cold]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

# Targets the lead was given for this pair, on the 2-core development machine (seconds).
TARGETS = {0.1: {"warm": 0.3, "cold": 5.0}, 0.03: {"warm": 2.5}}

# isojax stage -> (row label, the baseline steps it corresponds to). Stages not listed get their own name and no
# baseline figure; the rows follow whatever stages `MatchResult.timings` has (stages get split or fused).
STAGE_MAP = {
    "load": ("load + edge graph", ("read", "graph")),
    "diameter": ("diameter", ("diameter",)),
    "sampling": ("sampling", ("sampling",)),
    "base_geodesics": ("Dijkstra base rows", ("base_rows",)),
    "embedding": ("embedding", ("embedding",)),
    "sign_flips": ("sign flips", ("sign_flips",)),
    "spectral": ("spectral: embedding + sign flips + cost", ("embedding", "sign_flips")),
    "assignment": ("assignment", ("assignment",)),
    "greedy": ("greedy", ("greedy",)),  # the baseline's greedy step includes D_iso before and after
    "measures": ("measures (D_iso, v_iso)", ()),
    "orientation": ("orientation (no baseline step)", ()),
}


def _stage_label(stage: str, stages: list[str]) -> str:
    label = STAGE_MAP.get(stage, (stage, ()))[0]
    if stage == "greedy" and "measures" not in stages:
        label = "greedy + measures (D_iso, v_iso)"
    return label


def _target(radius: float, kind: str, value: float | None) -> str:
    goal = next((t[kind] for r, t in TARGETS.items() if abs(r - radius) < 1e-9 and kind in t), None)
    if goal is None:
        return ""
    if value is None:
        return f"<= {goal:g}"
    return f"<= {goal:g} ({'met' if value <= goal else 'missed'})"


def run_case(src, tgt, radius: float, sampling: str, args) -> list[list[str]]:
    import isojax

    config = isojax.MatchConfig.paper(radius=radius, sampling=sampling, seed=args.seed)
    label = f"r={radius:g} {sampling}"
    print(f"\n== {label} ==", flush=True)
    cold = bcold = None
    if not args.no_cold:
        cold = C.cold_isojax(src, tgt, config, mem_cap_gb=args.mem_cap_gb)
        print(C.describe_cold("isojax", cold), flush=True)
        bcold = C.cold_baseline(src, tgt, radius=radius, sampling=sampling, seed=args.seed, mem_cap_gb=args.mem_cap_gb)
        print(C.describe_cold("baseline", bcold), flush=True)
    ok_cold = cold is not None and "error" not in cold
    ok_bcold = bcold is not None and "error" not in bcold
    failures = []
    if cold is not None and not ok_cold:
        failures.append(("isojax cold process failed", cold))
    if bcold is not None and not ok_bcold:
        failures.append(("baseline cold process failed", bcold))

    iso = None
    if cold is None or ok_cold:
        iso, err = C.attempt(C.isojax_warm, src, tgt, config, repeats=args.repeats)
        if err:
            failures.append(("isojax warm runs failed", err))
            print(f"isojax warm runs FAILED: {C.error_text(err)}", flush=True)
        else:
            print(
                f"isojax warm: {iso['n']} / {iso['m']} bases, compiling call {iso['first']:.2f} s, end to end "
                f"{iso['e2e']:.3f} s, prepared {iso['prepared']:.3f} s (median of {iso['runs']}); XLA compiles in "
                f"warm runs: {C.summarize_compiles(iso['compiles_warm'])}",
                flush=True,
            )
            print("  stages: " + ", ".join(f"{k} {v:.3f}" for k, v in iso["stages"].items()), flush=True)
    else:
        print("isojax warm runs skipped: the cold process failed", flush=True)
    base = None
    if bcold is None or ok_bcold:
        base, err = C.attempt(
            C.baseline_warm, src, tgt, radius=radius, sampling=sampling, seed=args.seed, repeats=args.repeats
        )
        if err:
            failures.append(("baseline runs failed", err))
            print(f"baseline runs FAILED: {C.error_text(err)}", flush=True)
        else:
            print(
                f"baseline: {base['n']} / {base['m']} bases, end to end {base['e2e']:.3f} s (median of {base['runs']})",
                flush=True,
            )
            print("  steps: " + ", ".join(f"{k} {v:.3f}" for k, v in base["steps"].items()), flush=True)

    def get(d, key, ok=True):
        return d[key] if d is not None and ok and key in d else None

    rows = []

    def add(step, warm, cold_v, base_v, ratio_den, target=""):
        rows.append(
            [label, step, C.fmt_s(warm), C.fmt_s(cold_v), C.fmt_s(base_v), C.fmt_ratio(base_v, ratio_den), target]
        )

    def nm(d, ok=True):
        return f"{d['n']} / {d['m']}" if d is not None and ok else C.DASH

    rows.append([label, "bases n / m", nm(iso), nm(cold, ok_cold), nm(base), "", ""])
    stages = C.stage_names(iso["stages"] if iso else {}, cold["timings"] if ok_cold else {})
    for stage in stages:
        steps = STAGE_MAP.get(stage, (stage, ()))[1]
        w = iso["stages"].get(stage) if iso else None
        c = cold["timings"].get(stage, 0.0) if ok_cold else None
        b = sum(base["steps"][k] for k in steps) if steps and base else None
        add(_stage_label(stage, stages), w, c, b, w)
    w_after = get(iso, "after")
    c_after = C.after_dijkstra(cold["timings"]) if ok_cold else None
    add(
        "**after Dijkstra** (embedding, sign flips, assignment, greedy, measures)",
        w_after,
        c_after,
        get(base, "after"),
        w_after,
    )
    add(
        "sum of stages",
        get(iso, "stage_sum"),
        C.stage_sum(cold["timings"]) if ok_cold else None,
        base["steps"]["read"] + base["steps"]["total"] if base else None,
        get(iso, "stage_sum"),
    )
    e2e, prep = get(iso, "e2e"), get(iso, "prepared")
    add("**end to end, warm** (from the files)", e2e, None, get(base, "e2e"), e2e, _target(radius, "warm", e2e))
    add(
        "match on prepared meshes, warm (no file read / graph)",
        prep,
        None,
        get(base, "prepared"),
        prep,
        _target(radius, "warm", prep),
    )
    if not args.no_cold:
        imp, first, wall = get(cold, "import_s"), get(cold, "match_s", ok_cold), get(cold, "wall_s", ok_cold)
        add("cold: import", None, imp, get(bcold, "import_s"), imp)
        add("cold: first match (load, Dijkstra, compile)", None, first, get(bcold, "match_s", ok_bcold), first)
        add("**cold: process wall**", None, wall, get(bcold, "wall_s", ok_bcold), wall, _target(radius, "cold", wall))
        peak, bpeak = get(cold, "peak_mib"), get(bcold, "peak_mib")
        rows.append(
            [
                label,
                "peak RSS [MiB] (cold process)",
                "",
                C.fmt_mib(peak),
                C.fmt_mib(bpeak),
                C.fmt_ratio(bpeak, peak),
                "",
            ]
        )
    compiles_cold = str(cold["compiles"]) if cold is not None and "compiles" in cold else C.DASH
    rows.append([label, "XLA compiles", str(len(iso["compiles_warm"])) if iso else C.DASH, compiles_cold, "", "", ""])
    for what, err in failures:
        rows.append([label, what, "", "", "", "", C.error_text(err)])
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", default=str(C.DATA / "jump" / "1.obj"))
    ap.add_argument("--tgt", default=str(C.DATA / "jump" / "80.obj"))
    ap.add_argument("--radius", type=float, nargs="+", default=[0.1, 0.03])
    ap.add_argument("--sampling", nargs="+", choices=("random", "lowest"), default=["random"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3, help="warm runs (median reported); at least 3 for the docs")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold processes (and their peak memory)")
    ap.add_argument(
        "--mem-cap-gb",
        type=float,
        default=C.default_mem_cap_gb(),
        help="address-space cap of the cold processes, so a run out of memory fails cleanly "
        "(default: 3/4 of RAM); 0 for none",
    )
    args = ap.parse_args(argv)
    C.require_data(args.src, args.tgt)
    print(C.machine_line())
    print(f"pair: {args.src} -> {args.tgt}")
    load0 = C.load_average()
    rows = []
    for radius in args.radius:
        for sampling in args.sampling:
            rows += run_case(args.src, args.tgt, radius, sampling, args)
    header = ["case", "step", "isojax warm [s]", "isojax cold [s]", "baseline [s]", "baseline / isojax", "target [s]"]
    print("\n" + C.markdown_table(header, rows, align=["l", "l", "r", "r", "r", "r", "l"]))
    print(
        f"\nWarm: median of {args.repeats} runs in one process after a compiling call; each run starts from the "
        "files or from fresh MeshGeodesics (no cached Dijkstra rows). Cold: a fresh process (no persistent "
        "compilation cache); its per-stage figures include JIT compilation. Baseline: the same files, r and "
        "sampling rule (its own random draws, so its base counts differ); cold rows compare against a fresh "
        "baseline process. Ratios: baseline / isojax (above 1: isojax faster or smaller). Peak RSS: the cold "
        "process's VmHWM after the run (its ru_maxrss would include this parent process's size, which Linux "
        "carries across fork + exec)."
    )
    print(f"Load average {load0:.2f} at the start, {C.load_average():.2f} at the end ({C.machine_line()}).")
    print(f"Command: `{C.command_line()}`")
    return 0


if __name__ == "__main__":
    sys.exit(main())
