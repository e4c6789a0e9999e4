"""Shared helpers of the benchmark scripts: warm and cold timings of isojax and of the NumPy baseline, peak memory,
XLA compile counts, and Markdown tables.

Nothing here imports numpy, JAX or isojax at module level, so a child process started by `cold_isojax` pays for
those imports itself and its import time is honest.

Conventions used by every benchmark:

* warm: in this process, after a first `isojax.match` on the same inputs and configuration has compiled the jitted
  kernels; the median of ``repeats`` runs. Each warm run gets fresh `MeshGeodesics` objects (or reads the files), so
  no Dijkstra row cached by an earlier run is reused.
* cold: a fresh ``python -c`` process that imports isojax and runs one `isojax.match` from the files; its wall time is
  measured here, from spawning to exit. No persistent compilation cache (``JAX_COMPILATION_CACHE_DIR`` is removed
  from its environment).
* peak memory: the peak resident set of that child after its run, one child per method and configuration. On Linux
  this is ``VmHWM`` from ``/proc/self/status``, not ``ru_maxrss``: Linux carries ``ru_maxrss`` across fork + exec, so
  a child of a large benchmark process reports the parent's high-water mark (``ru_maxrss`` is kept in the result as
  ``maxrss_kib`` and used where /proc is missing).
* the baseline (`baseline_numpy.baseline_match`) runs in this process on the same files, radius and sampling rule.
"""

from __future__ import annotations

import gc
import json
import os
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent
DATA = Path(os.environ.get("ISOJAX_DATA", REPO.parent / "shared" / "data"))

# isojax's stages are read from `MatchResult.timings` (insertion order = pipeline order), so that the scripts follow
# the pipeline when stages are split or fused. Up to and including the Dijkstra rows:
BEFORE_DIJKSTRA = ("load", "diameter", "sampling", "base_geodesics")
# Not part of "after Dijkstra" (the paper's matching): the orientation check (NumPy) and ground-truth scoring.
EXTRA_STAGES = ("orientation", "ground_truth")
NOT_STAGES = ("total",)


def stage_names(*timings: dict) -> list[str]:
    """The stage names of one or more `MatchResult.timings`, in pipeline order (first seen first)."""
    return list(dict.fromkeys(k for tm in timings for k in tm if k not in NOT_STAGES))


def after_dijkstra(timings: dict) -> float:
    """Seconds of the stages after the Dijkstra rows: embedding, sign flips, assignment, greedy and measures,
    however the pipeline splits them (currently ``spectral``, ``assignment``, ``greedy``)."""
    return sum(v for k, v in timings.items() if k not in BEFORE_DIJKSTRA + EXTRA_STAGES + NOT_STAGES)


def stage_sum(timings: dict) -> float:
    return sum(v for k, v in timings.items() if k not in NOT_STAGES)


BASELINE_AFTER_DIJKSTRA = ("embedding", "sign_flips", "assignment", "greedy")  # its greedy step includes D_iso

_RESULT_TAG = "@@RESULT "


def now() -> float:
    return time.perf_counter()


def median(xs) -> float:
    return float(statistics.median(xs))


def import_baseline():
    """The `baseline_numpy` module next to this file."""
    if str(BENCH_DIR) not in sys.path:
        sys.path.insert(0, str(BENCH_DIR))
    import baseline_numpy

    return baseline_numpy


def require_data(*paths) -> None:
    missing = [str(p) for p in paths if not Path(p).is_file()]
    if missing:
        sys.exit(
            f"missing mesh file(s) {', '.join(missing)}: these benchmarks need the shared data set "
            f"(set ISOJAX_DATA to the folder holding it; looked in {DATA})"
        )


def default_mem_cap_gb() -> float:
    """Three quarters of the machine's memory: a child that needs more fails with MemoryError, not the OOM killer."""
    try:
        with open("/proc/meminfo") as f:
            kib = int(next(line for line in f if line.startswith("MemTotal")).split()[1])
        return round(0.75 * kib / 2**20, 1)
    except (OSError, StopIteration, ValueError):
        return 16.0


def machine_line() -> str:
    import jax

    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return (
        f"{os.cpu_count()} CPU(s), load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, python "
        f"{sys.version.split()[0]}, jax {jax.__version__} on {jax.default_backend()}"
    )


def load_average() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def command_line() -> str:
    """The command that produced this output, relative to the repository root when possible."""
    script = Path(sys.argv[0]).resolve()
    try:
        script = script.relative_to(REPO)
    except ValueError:
        pass
    return shlex.join(["python", str(script), *sys.argv[1:]])


# ----------------------------------------------------------------------------------------------------------------------
# compile counting (XLA backend compiles, through jax.monitoring)
# ----------------------------------------------------------------------------------------------------------------------
class CompileCounter:
    """Counts XLA backend compiles from the moment it is made; `take` returns and clears the names seen so far."""

    _EVENT = "/jax/core/compile/backend_compile_duration"

    def __init__(self):
        import jax.monitoring

        self._names: list[str] = []
        jax.monitoring.register_event_duration_secs_listener(self._listen)

    def _listen(self, event, duration, **kw):
        if event == self._EVENT:
            self._names.append(str(kw.get("fun_name", "?")))

    def take(self) -> list[str]:
        out, self._names = self._names, []
        return out


_COUNTER: CompileCounter | None = None


def compile_counter() -> CompileCounter:
    global _COUNTER
    if _COUNTER is None:
        _COUNTER = CompileCounter()
    return _COUNTER


def summarize_compiles(names: list[str]) -> str:
    if not names:
        return "0"
    counts: dict[str, int] = {}
    for n in names:
        counts[n] = counts.get(n, 0) + 1
    return f"{len(names)} (" + ", ".join(f"{k} x{v}" if v > 1 else k for k, v in counts.items()) + ")"


# ----------------------------------------------------------------------------------------------------------------------
# warm runs in this process
# ----------------------------------------------------------------------------------------------------------------------
def _ours(filename: str) -> bool:
    p = Path(filename)
    return p.parent.name == "isojax" or p.name == "baseline_numpy.py"


def attempt(fn, *args, **kwargs) -> tuple[object, dict | None]:
    """``(fn(*args, **kwargs), None)``, or ``(None, {"error": ..., "where": ...})`` if it raised (MemoryError, a
    library error, ...), so that one failing configuration does not end the benchmark."""
    import traceback

    try:
        return fn(*args, **kwargs), None
    except Exception as e:  # reported in the table
        frames = traceback.extract_tb(e.__traceback__)
        mine = [f for f in frames if _ours(f.filename)] or frames
        f = mine[-1]
        where = f"{Path(f.filename).parent.name}/{Path(f.filename).name}:{f.lineno} in {f.name}"
        return None, {"error": f"{type(e).__name__}: {str(e)[:200]}", "where": where}
    finally:
        gc.collect()


def fresh_geodesics(path):
    """A `MeshGeodesics` with no cached rows (the file is read, validated and its edge graph built here)."""
    import isojax

    return isojax.MeshGeodesics(isojax.load_mesh(str(path)))


def isojax_warm(src, tgt, config, *, repeats: int = 3, prepared: bool = True) -> dict:
    """Warm isojax timings: one compiling call, then ``repeats`` end-to-end runs from the files (and as many runs on
    prepared `MeshGeodesics`, which leave file reading, validation and the edge graph out).

    Returns a dict: ``stages`` (median seconds per stage of the end-to-end runs), ``e2e`` (median wall of
    ``isojax.match(src_path, tgt_path)``), ``after`` (median of `after_dijkstra`), ``prepared``
    (median wall on prepared meshes, or None), ``first`` (wall of the compiling call), ``n``, ``m``, ``radius``,
    ``compiles_first`` / ``compiles_warm`` (XLA compiles in the compiling call / in all warm runs), ``runs``.
    """
    import isojax

    cc = compile_counter()
    cc.take()
    gs, gt = fresh_geodesics(src), fresh_geodesics(tgt)
    t = now()
    res = isojax.match(gs, gt, config)
    first = now() - t
    compiles_first = cc.take()
    del gs, gt
    e2e, prep, timings = [], [], []
    for _ in range(repeats):
        gc.collect()
        t = now()
        res = isojax.match(str(src), str(tgt), config)
        e2e.append(now() - t)
        timings.append(dict(res.timings))
        if prepared:
            gs, gt = fresh_geodesics(src), fresh_geodesics(tgt)
            gc.collect()
            t = now()
            isojax.match(gs, gt, config)
            prep.append(now() - t)
            del gs, gt
    compiles_warm = cc.take()
    stages = {s: median([tm.get(s, 0.0) for tm in timings]) for s in stage_names(*timings)}
    return dict(
        stages=stages,
        e2e=median(e2e),
        after=median([after_dijkstra(tm) for tm in timings]),
        stage_sum=median([stage_sum(tm) for tm in timings]),
        prepared=median(prep) if prep else None,
        first=first,
        n=len(res.base_idx_src),
        m=len(res.base_idx_tgt),
        radius=res.radius,
        d_iso=res.d_iso / res.radius,
        compiles_first=compiles_first,
        compiles_warm=compiles_warm,
        runs=len(e2e),
    )


def baseline_warm(src, tgt, *, radius: float, sampling: str, seed: int, repeats: int = 3) -> dict:
    """The NumPy baseline in this process, end to end from the files (``trimesh.load(path, process=False)`` of both,
    then `baseline_match`), ``repeats`` times.

    Returns a dict: ``steps`` (median seconds per baseline step, plus ``read`` for the two file reads), ``e2e``
    (median wall), ``after`` (median of the summed `BASELINE_AFTER_DIJKSTRA` steps), ``prepared`` (median wall less
    file reading and the edge graph), ``n``, ``m``, ``d_iso`` (units of r).
    """
    import numpy as np
    import trimesh

    bl = import_baseline()
    runs = []
    for _ in range(repeats):
        gc.collect()
        t = now()
        A = trimesh.load(str(src), process=False)
        B = trimesh.load(str(tgt), process=False)
        Vs, Fs = np.asarray(A.vertices, np.float64), np.asarray(A.faces, np.int64)
        Vt, Ft = np.asarray(B.vertices, np.float64), np.asarray(B.faces, np.int64)
        t_read = now() - t
        res = bl.baseline_match(Vs, Fs, Vt, Ft, radius=radius, sampling=sampling, seed=seed)
        wall = now() - t
        runs.append(
            dict(
                read=t_read,
                wall=wall,
                timings=dict(res["timings"]),
                n=len(res["src_bases"]),
                m=len(res["tgt_bases"]),
                d_iso=res["d_iso"] / radius,
            )
        )
        del A, B, res
    keys = ("read", *bl.TIMING_KEYS)
    steps = {k: median([r["read"] if k == "read" else r["timings"][k] for r in runs]) for k in keys}
    return dict(
        steps=steps,
        e2e=median([r["wall"] for r in runs]),
        after=median([sum(r["timings"][k] for k in BASELINE_AFTER_DIJKSTRA) for r in runs]),
        prepared=median([r["wall"] - r["read"] - r["timings"]["graph"] for r in runs]),
        n=runs[-1]["n"],
        m=runs[-1]["m"],
        d_iso=runs[-1]["d_iso"],
        runs=len(runs),
    )


# ----------------------------------------------------------------------------------------------------------------------
# cold runs: one fresh process each
# ----------------------------------------------------------------------------------------------------------------------
_CHILD_PRELUDE = r"""
import json, os, resource, sys, time, traceback
_t_start = time.perf_counter()
args = json.loads(sys.argv[1])
if args["mem_cap"]:
    cap = int(args["mem_cap"])
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
out = {}

def _peak_kib():
    # ru_maxrss of a process started by fork + exec keeps the parent's high-water mark (Linux carries it across
    # exec), so a child of a large benchmark process would report the parent's size. VmHWM belongs to this process's
    # own address space; ru_maxrss is the fallback where /proc is missing.
    try:
        with open("/proc/self/status") as f:
            return int(next(ln for ln in f if ln.startswith("VmHWM")).split()[1])
    except (OSError, StopIteration, ValueError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

def _where(e):
    frames = traceback.extract_tb(e.__traceback__)
    mine = [f for f in frames if os.path.basename(os.path.dirname(f.filename)) == "isojax"
            or os.path.basename(f.filename) == "baseline_numpy.py"] or frames
    f = mine[-1]
    here = os.path.join(os.path.basename(os.path.dirname(f.filename)), os.path.basename(f.filename))
    return f"{here}:{f.lineno} in {f.name}"
"""

_CHILD_ISOJAX = (
    _CHILD_PRELUDE
    + r"""
t0 = time.perf_counter()
import isojax
import jax.monitoring
out["import_s"] = time.perf_counter() - t0
compiles = []

def _listen(ev, d, **kw):
    if ev == "/jax/core/compile/backend_compile_duration":
        compiles.append(kw.get("fun_name"))

jax.monitoring.register_event_duration_secs_listener(_listen)
try:
    cfg = isojax.MatchConfig(**args["config"])
    t0 = time.perf_counter()
    res = isojax.match(args["src"], args["tgt"], cfg)
    out["match_s"] = time.perf_counter() - t0
    out.update(timings=res.timings, n=len(res.base_idx_src), m=len(res.base_idx_tgt), radius=res.radius,
               d_iso=res.d_iso)
except BaseException as e:
    out["error"] = f"{type(e).__name__}: {str(e)[:200]}"
    out["where"] = _where(e)
out["compiles"] = len(compiles)
out["maxrss_kib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
out["peak_kib"] = _peak_kib()
out["child_s"] = time.perf_counter() - _t_start
print("@@RESULT " + json.dumps(out), flush=True)
"""
)

_CHILD_BASELINE = (
    _CHILD_PRELUDE
    + r"""
t0 = time.perf_counter()
sys.path.insert(0, args["bench_dir"])
import numpy as np
import trimesh
import baseline_numpy
out["import_s"] = time.perf_counter() - t0
try:
    t0 = time.perf_counter()
    A = trimesh.load(args["src"], process=False)
    B = trimesh.load(args["tgt"], process=False)
    res = baseline_numpy.baseline_match(
        np.asarray(A.vertices, np.float64), np.asarray(A.faces, np.int64),
        np.asarray(B.vertices, np.float64), np.asarray(B.faces, np.int64),
        radius=args["radius"], sampling=args["sampling"], seed=args["seed"])
    out["match_s"] = time.perf_counter() - t0
    out.update(timings=res["timings"], n=len(res["src_bases"]), m=len(res["tgt_bases"]))
except BaseException as e:
    out["error"] = f"{type(e).__name__}: {str(e)[:200]}"
    out["where"] = _where(e)
out["maxrss_kib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
out["peak_kib"] = _peak_kib()
out["child_s"] = time.perf_counter() - _t_start
print("@@RESULT " + json.dumps(out), flush=True)
"""
)


def _run_child(code: str, args: dict, timeout: float) -> dict:
    env = dict(os.environ)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    t = now()
    try:
        p = subprocess.run(
            [sys.executable, "-c", code, json.dumps(args)],
            capture_output=True,
            text=True,
            env=env,
            timeout=timeout,
            cwd=str(REPO),
        )
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s", "wall_s": now() - t}
    wall = now() - t
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith(_RESULT_TAG)]
    if lines:
        out = json.loads(lines[-1][len(_RESULT_TAG) :])
    else:
        tail = (p.stderr.strip().splitlines() or ["no output"])[-1]
        how = f"killed by signal {-p.returncode}" if p.returncode < 0 else f"exit status {p.returncode}"
        out = {"error": f"child {how}: {tail[:200]}"}
    out["wall_s"] = wall
    if "peak_kib" in out:
        out["peak_mib"] = out["peak_kib"] / 1024.0
    return out


def cold_isojax(src, tgt, config, *, mem_cap_gb: float | None, timeout: float = 1800) -> dict:
    """One fresh process: ``import isojax`` and one ``isojax.match(src_path, tgt_path, config)``.

    Returns a dict: ``wall_s`` (spawn to exit), ``import_s``, ``match_s`` (the first match: loading, Dijkstra and
    JIT compilation included), ``timings`` (its stages), ``peak_mib`` (see the module docstring), ``compiles``,
    ``n``, ``m``; or ``error`` (and ``where``) if it failed, for instance with MemoryError under the ``mem_cap_gb``
    address-space cap.
    """
    import dataclasses

    args = dict(
        src=str(src),
        tgt=str(tgt),
        config=dataclasses.asdict(config),
        mem_cap=int(mem_cap_gb * 2**30) if mem_cap_gb else 0,
    )
    return _run_child(_CHILD_ISOJAX, args, timeout)


def cold_baseline(
    src, tgt, *, radius: float, sampling: str, seed: int, mem_cap_gb: float | None, timeout: float = 1800
) -> dict:
    """One fresh process: import numpy, scipy, trimesh and the baseline, read both files, run `baseline_match`."""
    args = dict(
        src=str(src),
        tgt=str(tgt),
        radius=radius,
        sampling=sampling,
        seed=seed,
        bench_dir=str(BENCH_DIR),
        mem_cap=int(mem_cap_gb * 2**30) if mem_cap_gb else 0,
    )
    return _run_child(_CHILD_BASELINE, args, timeout)


# ----------------------------------------------------------------------------------------------------------------------
# formatting
# ----------------------------------------------------------------------------------------------------------------------
DASH = "—"


def fmt_s(x) -> str:
    """Seconds: 4 significant figures at most, 3 decimals at most."""
    if x is None:
        return DASH
    x = float(x)
    if x >= 100:
        return f"{x:.0f}"
    if x >= 10:
        return f"{x:.1f}"
    if x >= 1:
        return f"{x:.2f}"
    return f"{x:.3f}"


def fmt_ratio(num, den) -> str:
    if num is None or den is None or den <= 0:
        return DASH
    r = float(num) / float(den)
    return f"{r:.0f}x" if r >= 100 else f"{r:.1f}x" if r >= 10 else f"{r:.2f}x"


def fmt_mib(x) -> str:
    return DASH if x is None else f"{float(x):.0f}"


def markdown_table(header: list[str], rows: list[list[str]], align: list[str] | None = None) -> str:
    """A GitHub Markdown table; ``align`` is one of 'l' / 'r' per column (default: first left, others right)."""
    align = align or ["l"] + ["r"] * (len(header) - 1)
    sep = ["---:" if a == "r" else ":---" for a in align]
    cells = [[str(c).replace("|", "\\|") for c in row] for row in rows]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(sep) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in cells]
    return "\n".join(lines)


def describe_cold(what: str, cold: dict) -> str:
    """One progress line for a cold process (`cold_isojax` or `cold_baseline`)."""
    head = f"{what} cold process: {cold.get('wall_s', 0.0):.2f} s wall"
    if "error" in cold:
        return f"{head}, FAILED: {error_text(cold)}"
    extra = f", {cold['compiles']} XLA compiles" if "compiles" in cold else ""
    return (
        f"{head} (import {cold['import_s']:.2f} s, first match {cold['match_s']:.2f} s, {cold['n']} / {cold['m']} "
        f"bases, peak {cold['peak_mib']:.0f} MiB{extra})"
    )


def error_text(cold: dict) -> str:
    where = f" at {cold['where']}" if cold.get("where") else ""
    return f"{cold['error']}{where}"
