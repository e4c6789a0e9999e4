"""The command line: ``isojax match`` and ``isojax demo``, a thin layer over `isojax.match` and `isojax.demo`.

Every matching flag sets one `MatchConfig` field and a flag left out is not passed at all, so the defaults live in
`MatchConfig` alone. Bad input (a bad flag included) exits with status 2 after one stderr line
``isojax: error: <message>``; a bug exits with status 1 and a traceback. SIGINT, SIGTERM and SIGHUP stop a run with
status 128 + the signal's number after one line ``isojax: interrupted by ...``, leaving no temporary file. The JSON
result is written atomically, only as a regular file and never onto an input (`isojax._files.check_output`): a failed
or interrupted run leaves no file and clobbers none. A reader that closes stdout early (``| head``) costs nothing:
printing stops silently and the run ends as it would have.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import math
import os
import signal
import sys
import threading
import time
import traceback
import typing
import warnings
from pathlib import Path

from . import _files
from . import config as _config_module
from ._files import atomic_write, json_text
from .config import MatchConfig
from .errors import IsojaxError

__all__ = ["main", "build_parser", "format_summary"]

_DEFAULTS = {f.name: f.default for f in dataclasses.fields(MatchConfig)}
_CHOICES = {
    "sampling": typing.get_args(_config_module.Sampling),
    "assignment_cost": typing.get_args(_config_module.AssignmentCost),
    "greedy": typing.get_args(_config_module.Greedy),
    "moves": typing.get_args(_config_module.Moves),
    "flips": typing.get_args(_config_module.Flips),
    "soft": typing.get_args(_config_module.Soft),
    "assignment_solver": typing.get_args(_config_module.AssignmentSolver),
}
_FLIP_NOTE = "the map reverses orientation: likely a left/right symmetric flip"


class CliError(Exception):
    """Bad input the command line itself finds (an output path that cannot be written)."""


class _UsageError(Exception):
    """A bad command line, as argparse words it (one line); ``prog`` names the (sub)command whose --help helps."""

    def __init__(self, message: str, prog: str):
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    """argparse, except that a usage error raises `_UsageError` instead of printing the usage and exiting: `main`
    prints it as one ``isojax: error:`` line."""

    def error(self, message):
        raise _UsageError(message, self.prog)


# ---------------------------------------------------------------------------------------------------------------------
# The parser


def _default(field: str) -> str:
    return f"(default: {_DEFAULTS[field]})"


def _add_config_flags(p: argparse.ArgumentParser, fields: tuple[str, ...]) -> None:
    p.add_argument("--preset", choices=("isojax", "paper"), default="isojax",
                   help="isojax: hypotheses tracked coarse to fine, vertex refinement and a dense map (symmetric "
                   "flips resolved); paper: exactly the paper's method, base vertices only (default: isojax)")
    """Flags for some `MatchConfig` fields; each has ``dest`` = the field and is absent from the namespace if unset."""
    S = argparse.SUPPRESS
    if "radius" in fields or "n_bases" in fields:
        g = p.add_mutually_exclusive_group() if "n_bases" in fields else p
        g.add_argument(
            "--radius",
            type=float,
            default=S,
            metavar="R",
            help="patch radius r, a fraction of the maximum geodesic distance; bases are at least r apart "
            f"{_default('radius')}",
        )
        if "n_bases" in fields:
            g.add_argument(
                "--n-bases",
                dest="n_bases",
                type=int,
                default=S,
                metavar="N",
                help="instead of --radius: search the radius that gives about N bases on the source",
            )
    if "k" in fields:
        p.add_argument(
            "--k",
            type=int,
            default=S,
            metavar="K",
            help=f"dimension of the spectral embedding; 2^K sign patterns are searched {_default('k')}",
        )
    if "seed" in fields:
        p.add_argument(
            "--seed",
            type=int,
            default=S,
            metavar="S",
            help=f"seed of the random base sampling (the target uses S + 1) {_default('seed')}",
        )
    helps = {
        "sampling": "rule for the next base: random, lowest vertex index, or farthest point",
        "assignment_cost": "initial-matching cost: spectral L2, or L2 plus patch curvature",
        "greedy": "greedy refinement: the paper's sequential traversal, batched proposals, or none",
        "moves": "greedy moves: the paper's pseudocode, or injective swaps",
        "flips": "sign pattern: the paper's lowest L, or the best orientation-keeping map of the 4 lowest",
        "soft": "the soft-isometry solver: off, as the initial matching, or as a refiner after the greedy",
        "assignment_solver": "Hungarian solver for the initial matching (both give the same matching)",
    }
    for field, text in helps.items():
        if field in fields:
            p.add_argument(f"--{field.replace('_', '-')}", dest=field, choices=_CHOICES[field], default=S,
                           help=f"{text} {_default(field)}")
    if "largest_component" in fields:
        p.add_argument(
            "--largest-component",
            dest="largest_component",
            action="store_true",
            default=S,
            help="keep the largest connected component of a mesh instead of rejecting the mesh",
        )
    if "allow_nonmanifold" in fields:
        p.add_argument(
            "--allow-nonmanifold",
            dest="allow_nonmanifold",
            action="store_true",
            default=S,
            help="proceed (with a warning) on meshes with edges shared by more than two faces",
        )


def build_parser() -> argparse.ArgumentParser:
    """The ``isojax`` argument parser (subcommands ``match`` and ``demo``)."""
    from . import __version__

    parser = _Parser(
        prog="isojax",
        description="3D shape correspondence by isometry-driven greedy optimization (Sahillioglu & Yemez 2010): "
        "match base vertices of two nearly isometric triangle meshes.",
        epilog="Distances are reported in units of r = patch radius. Exit status: 0 success, 2 bad input, 1 a bug, "
        "128 + N stopped by signal N (130: Ctrl-C).",
    )
    parser.add_argument("--version", action="version", version=f"isojax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    m = sub.add_parser(
        "match",
        help="match two mesh files and write the correspondence as JSON",
        description="Match the base vertices of SOURCE and TARGET (any format trimesh reads: OFF, PLY, OBJ, ...; "
        "vertex order is kept), print a summary and write the result as JSON.",
    )
    m.add_argument("source", metavar="SOURCE", help="source mesh file")
    m.add_argument("target", metavar="TARGET", help="target mesh file")
    m.add_argument("-o", "--output", default=None, metavar="OUT.json",
                   help="also write the result as JSON (every key is explained in README.md)")
    _add_config_flags(m, tuple(_DEFAULTS))
    m.add_argument(
        "--ground-truth",
        dest="ground_truth",
        default=None,
        metavar="GT",
        help="score the result against a known map: 'identity' (same vertex order), MAP.txt (one "
        "'source_vertex target_vertex' pair per line, 0-based) or SRC.vts,TGT.vts (1-based, line i "
        "matches line i)",
    )
    m.add_argument("--dense", action="store_true", help="add \"dense_map\" to OUT.json: the target vertex of every "
                   "source vertex, both in the input files' vertex order (the default method)")
    m.add_argument("--export", default=None, metavar="DIR", help="write DIR/source.ply and DIR/target.ply coloured "
                   "through the dense map (MeshLab, Polyscope) and DIR/pair.png (the default method)")
    m.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    m.set_defaults(run=_cmd_match)

    d = sub.add_parser(
        "demo",
        help="run the whole method on a built-in generated pair (no files needed)",
        description="Match the two poses of a generated creature (ground truth: identity) and print the measures "
        "before and after greedy.",
    )
    d.add_argument("-o", "--output", default=None, metavar="OUT.json", help="also write the result as JSON")
    d.add_argument("--export", default=None, metavar="DIR", help="write the pair coloured through the dense map: "
                   "DIR/source.ply, DIR/target.ply and DIR/pair.png")
    _add_config_flags(d, ("radius", "seed", "sampling", "greedy", "moves", "flips"))
    d.set_defaults(run=_cmd_demo)

    e = sub.add_parser(
        "evaluate",
        help="evaluate isojax (and peer methods) on every pair of a dataset folder",
        description="Match every pair of DATASET_DIR (a folder of same-connectivity poses, ground truth identity; or "
        "a folder of meshes with corres/NAME.vts beside them) under an honest protocol and write OUT_DIR/pairs.jsonl, "
        "summary.md, princeton.csv and princeton.png.",
    )
    e.add_argument("dataset", metavar="DATASET_DIR", help="dataset folder")
    e.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="folder for the report files")
    e.add_argument("--pairs", default=None, metavar="FILE|all", help="pairs to run: 'all' (every ordered pair of "
                   "shapes within a class, self-pairs included), or a FILE of 'SOURCE TARGET' lines (file stems); "
                   "default: the dataset's test_pairs.txt, else all unordered pairs within each shape")
    e.add_argument("--limit", type=int, default=None, metavar="N", help="only the first N pairs")
    e.add_argument("--protocol", choices=("honest", "paper"), default="honest",
                   help="honest: target shuffled and moved, bases sampled independently (random rule); paper: "
                   "lowest-index sampling, no shuffle, as in the paper's Table 1 (default: honest)")
    e.add_argument("--peers", default="", metavar="LIST", help="comma-separated peer methods run on the same base "
                   "distances: gw, entropic-gw, ott-gw, zoomout, zoomout-orient (pyFM ZoomOut with its orientation "
                   "term); needs pip install 'isojax[peers]'")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.add_argument("--resume", action="store_true", help="continue a stopped run in OUT_DIR: keep the pairs already "
                   "in its pairs.jsonl and run the others")
    e.add_argument("--cache", default=None, metavar="DIR", help="geodesic cache folder (one file per mesh, keyed by "
                   "its content), shared by later runs (default: $XDG_CACHE_HOME/isojax/geodesics)")
    e.add_argument("--no-cache", dest="no_cache", action="store_true", help="no geodesic cache on disk")
    where = e.add_mutually_exclusive_group()
    where.add_argument("--dask", default=None, metavar="ADDRESS", help="run on an existing Dask cluster (scheduler "
                       "address, e.g. tcp://host:8786; --cache must be a folder every worker reads and writes); "
                       "needs pip install 'isojax[dask]'")
    where.add_argument("--workers", type=int, default=None, metavar="N", help="start a local Dask cluster of N "
                       "worker processes for the run")
    _add_config_flags(e, ("radius", "seed", "k", "moves", "greedy"))
    e.set_defaults(run=_cmd_evaluate)
    return parser


def _config_from(args: argparse.Namespace) -> MatchConfig:
    make = MatchConfig.paper if getattr(args, "preset", None) == "paper" else MatchConfig
    return make(**{f: getattr(args, f) for f in _DEFAULTS if hasattr(args, f)})


# ---------------------------------------------------------------------------------------------------------------------
# Commands

#: Set to 0 (or "off") to run without JAX's persistent compilation cache.
CACHE_ENV = "ISOJAX_COMPILE_CACHE"


def compile_cache_dir() -> Path:
    """The per-user folder of compiled kernels: ``$XDG_CACHE_HOME/isojax/jax`` (default ``~/.cache/isojax/jax``)."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "isojax" / "jax"


def _enable_compile_cache() -> None:
    """Turn on JAX's persistent compilation cache for this command (the library itself never does).

    A second run of a command then loads its kernels from disk instead of compiling them (about 1 s of a cold start).
    ``ISOJAX_COMPILE_CACHE=0`` turns it off; a folder that cannot be created is skipped silently.
    """
    if os.environ.get(CACHE_ENV, "").strip().lower() in ("0", "off", "false", "no"):
        return
    folder = compile_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


def _cmd_match(args: argparse.Namespace) -> int:
    import isojax
    import isojax.pipeline  # noqa: F401 - JAX and the stages load here, before any stage is timed
    from isojax._timing import StageTimer
    from isojax.eval.groundtruth import parse_ground_truth

    config = _config_from(args)
    with _AtomicJSON(args.output) as out:
        # Load and check both meshes and the ground truth before any costly stage, so bad input fails fast.
        tm = StageTimer()
        with tm("load"):
            geo_src, geo_tgt = isojax.prepare(args.source, args.target, config)
            gt = parse_ground_truth(args.ground_truth, geo_src.mesh.n_input_vertices, geo_tgt.mesh.n_input_vertices)
        t_load = tm.t["load"]
        _enable_compile_cache()
        _check_dense(args, config)
        export = _export_paths(args)
        result = isojax.match(geo_src, geo_tgt, config, ground_truth=gt)
        # match() saw loaded meshes, so its "load" stage is ~0; add the loading done above.
        t = dict(result.timings)
        t["load"], t["total"] = t.get("load", 0.0) + t_load, t.get("total", 0.0) + t_load
        result = dataclasses.replace(result, timings=t, labels={"source": args.source, "target": args.target})
        d = result.to_dict(dense=args.dense)
        if export is not None:
            _export(result, geo_src.mesh, geo_tgt.mesh, export)
        out.write(d)
    if not args.quiet:
        n_src, n_tgt = geo_src.mesh.n_vertices, geo_tgt.mesh.n_vertices
        header = f"source {args.source} ({n_src:,} vertices) -> target {args.target} ({n_tgt:,} vertices)"
        print(format_summary(d, header=header))
        if args.output is not None:
            print(f"wrote {args.output}")
        if export is not None:
            print(f"wrote {export}/source.ply, target.ply, pair.png")
    return 0


def _check_dense(args, config: MatchConfig) -> None:
    if (getattr(args, "dense", False) or getattr(args, "export", None) is not None) and config.method != "tracked":
        flag = "--dense" if getattr(args, "dense", False) else "--export"
        raise CliError(f"{flag} needs a dense map, which only the default method makes; leave out --preset paper")


def _export_paths(args) -> Path | None:
    """The --export folder, checked before any costly stage: each of its files can be written and is no input."""
    if getattr(args, "export", None) is None:
        return None
    from isojax._files import check_output

    folder = Path(args.export)
    if folder.exists() and not folder.is_dir():
        raise CliError(f"--export {args.export}: not a folder; pass a folder (it is created if missing)")
    if not folder.exists():
        if not folder.absolute().parent.is_dir():
            raise CliError(f"--export {args.export}: its parent folder does not exist; create it or choose another "
                           "folder")
        return folder
    for name in ("source.ply", "target.ply", "pair.png"):
        check_output(folder / name)
    return folder


def _export(result, mesh_src, mesh_tgt, folder: Path) -> None:
    from isojax.viz import export_pair

    export_pair(result.dense_map, mesh_src, mesh_tgt, folder)


def _cmd_demo(args: argparse.Namespace) -> int:
    import isojax
    from isojax.demo import make_demo_pair

    config = _config_from(args)
    with _AtomicJSON(args.output) as out:
        t0 = time.perf_counter()
        pair = make_demo_pair()
        t_make = time.perf_counter() - t0
        _enable_compile_cache()
        _check_dense(args, config)
        export = _export_paths(args)
        result = isojax.match(
            (pair.source_vertices, pair.faces), (pair.target_vertices, pair.faces), config, ground_truth="identity"
        )
        if export is not None:
            from isojax.mesh import load_mesh

            _export(result, load_mesh((pair.source_vertices, pair.faces), name="demo source"),
                    load_mesh((pair.target_vertices, pair.faces), name="demo target"), export)
        result = dataclasses.replace(result, labels={"source": "demo (rest pose)", "target": "demo (walk pose)",
                                                     "description": pair.description})
        d = result.to_dict()
        out.write(d)
    print(f"demo: {pair.description} (generated in {t_make:.1f} s)")
    print(format_summary(d))
    if args.output is not None:
        print(f"wrote {args.output}")
    if export is not None:
        print(f"wrote {export}/source.ply, target.ply, pair.png")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from isojax.eval.evaluation import Interrupted, run_evaluation

    _enable_compile_cache()
    config = _config_from(args)
    if args.limit is not None and args.limit < 1:
        raise CliError(f"--limit {args.limit} must be at least 1")
    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers {args.workers} must be at least 1")
    peers = tuple(p.strip() for p in args.peers.split(",") if p.strip())
    cache = None if args.no_cache else args.cache or str(compile_cache_dir().parent / "geodesics")
    dask, cluster = args.dask, None
    if args.workers is not None:
        from isojax.eval.distributed import local_cluster

        dask, cluster = local_cluster(args.workers)
    try:
        run_evaluation(args.dataset, args.output, pairs_file=args.pairs, limit=args.limit, protocol=args.protocol,
                       config=config, seed=config.seed, peers=peers, progress=None if args.quiet else sys.stderr,
                       resume=args.resume, cache_dir=cache, dask=dask)
    except KeyboardInterrupt as e:
        signum = e.signum if isinstance(e, Interrupted) else 2
        print(f"isojax: stopped; the finished pairs are in {args.output}/pairs.jsonl and summary.md (--resume "
              "continues)", file=sys.stderr)
        return 128 + signum
    finally:
        if cluster is not None:
            dask.close()
            cluster.close()
    print(open(os.path.join(args.output, "summary.md")).read())
    print(f"wrote {args.output}/pairs.jsonl, summary.md, pairs.md, princeton.csv, princeton.png")
    return 0


# ---------------------------------------------------------------------------------------------------------------------
# The summary


def _f(x) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.3f}"


def _pct(x) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.0f}%"


def format_summary(d: dict, header: str | None = None) -> str:
    """A few human-readable lines from a `MatchResult.to_dict` dictionary (what ``isojax match`` prints)."""
    lines = [header] if header else []
    lines += _tracked_summary(d) if d["method"] == "tracked" else _paper_summary(d)
    t = d["timings"]
    stages = sorted(((v, k) for k, v in t.items() if k not in ("total", "compile")), reverse=True)[:3]
    total = t.get("total", sum(t.values()))
    compiled = f", of which compiling {t['compile']:.2f} s" if t.get("compile", 0) >= 0.005 else ""
    lines.append(f"time: {total:.2f} s total{compiled}; " + ", ".join(f"{k} {v:.2f} s" for v, k in stages))
    return "\n".join(lines)


def _paper_summary(d: dict) -> list[str]:
    p = d["paper"]
    lines = [f"bases: {d['n_source_bases']} on the source, {d['n_target_bases']} on the target, patch radius r = "
             f"{d['radius']:.4g} of the maximum geodesic distance",
             "distances below are in units of r = patch radius (0 = perfect; 1 = off by one patch radius)"]
    if d["config"]["greedy"] == "off":
        how = "greedy off"
    else:
        sweeps = f"{p['n_sweeps']} sweep{'s' if p['n_sweeps'] != 1 else ''}"
        how = f"{d['config']['greedy']} greedy, {sweeps}, " + ("converged" if p["converged"] else "not converged")
    lines.append(f"  D_iso   (mean isometric distortion, Eq. 1)  {_f(p['d_iso_initial'])} -> {_f(d['d_iso'])}"
                 f" after greedy ({how})")
    lines.append(f"  v_iso*  (worst base distortion, Eq. 2)      {_f(p['v_iso_max_initial'])} -> {_f(d['v_iso_max'])}")
    if d["unmatched_source"]:
        lines.append(f"  {len(d['unmatched_source'])} source bases left unmatched (more source than target bases)")
    if p.get("n_shared_targets"):
        lines.append(f"  {p['n_shared_targets']} target bases are each matched by two or more source bases (the "
                     "paper's moves allow it; --moves swap keeps the map one-to-one)")
    o0, o = p["orientation_initial"], d["orientation"]
    lines.append(f"orientation: {_pct(o0)} -> {_pct(o)} of neighboring base triples keep their orientation")
    if o is not None and math.isfinite(o) and o < 0.5:
        lines.append(f"  note: {_FLIP_NOTE}")
    if "d_ground" in d:
        scored = f", {d['n_scored']} bases scored" if "n_scored" in d else ""
        lines.append(
            f"ground truth ({d['ground_truth']}{scored}): distance from each match to the true image, in units of r"
        )
        lines.append(f"  D_ground  (mean, Eq. 3)   {_f(d['d_ground_initial'])} -> {_f(d['d_ground'])}"
                     + ("  (a whole-body confusion: above 2 r)" if d.get("confused") else ""))
        lines.append(f"  v_ground* (worst, Eq. 4)  {_f(d['v_ground_max_initial'])} -> {_f(d['v_ground_max'])}")
        lines.append(f"  floor                     {_f(d['d_ground_floor'])}  (true image to its nearest target "
                     "base: the best any base map can reach)")
        if d.get("gt_extension_max", 0.0) > 0:
            lines.append(f"  (a partial map: true images of unlisted bases come from listed vertices up to "
                         f"{_f(d['gt_extension_max'])} r away)")
    return lines


def _tracked_summary(d: dict) -> list[str]:
    tr = d["tracked"]
    c = tr["choice"]
    n_h, n_s = len(tr["hypotheses"]), len(c["survivors"])
    winner = tr["hypotheses"][c["winner"]]
    lines = [f"bases: {d['n_source_bases']} on the source, each mapped to a target vertex; patch radius r = "
             f"{d['radius']:.4g} of the maximum geodesic distance",
             "distances below are in units of r = patch radius (0 = perfect; 1 = off by one patch radius)",
             f"hypotheses: {n_h} candidate maps tracked from r to r/2, {n_s} kept after the orientation check; "
             f"hypothesis {c['winner']} chosen at the dense level"
             + (f" over {c['runner_up']} by a margin of {c['margin']:.3f}" if c["runner_up"] >= 0 else "")
             + (" (ambiguous: below 0.05)" if c["runner_up"] >= 0 and c["margin"] < 0.05 else ""),
             f"  D_iso   (mean isometric distortion, Eq. 1)  {_f(winner['d_iso_coarse'])} -> {_f(d['d_iso'])} (the "
             "winner base to base at r -> its images at the refined vertices)",
             f"  orientation: {_pct(d['orientation'])} of neighboring base triples keep their orientation",
             "dense map: every source vertex has a target vertex (--dense writes it, --export colours it)"]
    if tr["exact_isometry"]:
        lines.append("  an exact isometry (a relabelled copy): the map was snapped to it")
    if d.get("orientation") is not None and math.isfinite(d["orientation"]) and d["orientation"] < 0.5:
        lines.append(f"  note: {_FLIP_NOTE}")
    if "d_ground" in d:
        lines.append(f"ground truth ({d['ground_truth']}, {d.get('n_scored', '?')} bases scored): distance from each "
                     "image to the true image, in units of r")
        lines.append(f"  D_ground  (mean, Eq. 3)   {_f(d['d_ground'])}"
                     + ("  (a whole-body confusion: above 2 r)" if d.get("confused") else ""))
        lines.append(f"  v_ground* (worst, Eq. 4)  {_f(d['v_ground_max'])}")
        lines.append(f"  floor of a base map       {_f(d['d_ground_floor'])}  (true image to its nearest target "
                     "base; vertex-level images go below it)")
        if "dense_mean" in d:
            lines.append(f"  dense map: mean error {d['dense_mean']:.4f} sqrt(area), {_pct(d['dense_within_005'])} "
                         "of vertices within 0.05 (Princeton protocol)")
    return lines


# ---------------------------------------------------------------------------------------------------------------------
# Atomic JSON output


class _AtomicJSON:
    """Writes one JSON document to ``path`` atomically (`isojax._files.atomic_write`).

    The destination is checked on entry (`isojax._files.check_output`: its folder exists and takes a new file, it is
    not a directory, a special file or an input of the run), so a path that must not be written fails before any
    work; a failed or interrupted run leaves an existing ``path`` as it was. ``path=None`` writes nothing.
    """

    def __init__(self, path):
        self.path = None if path is None else os.fspath(path)

    def __enter__(self):
        if self.path is not None:
            _files.check_output(self.path)
        return self

    def write(self, obj) -> None:
        if self.path is not None:
            _checkpoint()  # a signal that library code swallowed still stops the run before the file appears
            atomic_write(self.path, json_text(obj))

    def __exit__(self, *exc):
        return False


# ---------------------------------------------------------------------------------------------------------------------
# Entry point


def _one_line(msg: str) -> str:
    return " ".join(str(msg).split())


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread when SIGINT, SIGTERM or SIGHUP arrives during `main` (a KeyboardInterrupt, so code
    that cleans up on Ctrl-C cleans up on the others too)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class _Signals:
    """The signal handling of one `main` call: installed first, before anything slow, and removed at the end.

    SIGINT, SIGTERM and SIGHUP each raise `Interrupted` in the main thread and are remembered, so that a signal which
    library code swallowed (an ``except BaseException`` in an import, a callback whose exceptions Python ignores)
    still stops the run at the next stage boundary and before the output file appears. A signal that was ignored when
    isojax started (SIGHUP under nohup, SIGINT in a shell's background job) stays ignored.
    """

    NAMES = ("SIGINT", "SIGTERM", "SIGHUP")

    def __init__(self):
        self.received: int | None = None
        self._raising = False  # armed at the end of __enter__: a signal before that is noted, then raised by check()
        self._old: dict = {}
        self._hook = None

    def __enter__(self) -> _Signals:
        for name in self.NAMES:
            sig = getattr(signal, name, None)
            if sig is None:
                continue
            try:
                if signal.getsignal(sig) is signal.SIG_IGN:
                    continue
                self._old[sig] = signal.signal(sig, self._handler)
            except (ValueError, OSError):  # not the main thread: signals are not ours to handle
                pass
        self._hook, sys.unraisablehook = sys.unraisablehook, self._unraisable
        self._raising = True
        return self

    def _handler(self, signum, frame):
        if self.received is None:
            self.received = signum
        if self._raising:
            raise Interrupted(signum)

    def _unraisable(self, unraisable):
        # Our exception, raised where Python cannot propagate it (a gc callback): noted already, acted on at the next
        # check; printing "Exception ignored in ..." would break the one-line promise.
        if self.received is not None and isinstance(unraisable.exc_value, KeyboardInterrupt):
            return
        self._hook(unraisable)

    def check(self) -> None:
        """Raise `Interrupted` if a signal has arrived (and was perhaps swallowed)."""
        if self.received is not None and self._raising:
            raise Interrupted(self.received)

    def hold(self) -> None:
        """From now on signals are only noted (while cleaning up and reporting)."""
        self._raising = False

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError):
                pass
        sys.unraisablehook = self._hook
        return False


_active_signals: list[_Signals] = []


def _checkpoint() -> None:
    """Stop here if a signal arrived during the current `main` call."""
    if _active_signals:
        _active_signals[-1].check()


class _QuietPipe:
    """A text stream that goes quiet, without an error, once its reader has gone (``isojax match ... | head``).

    The file descriptor is then pointed at /dev/null, so Python's own flush at exit cannot fail either.
    """

    def __init__(self, stream):
        self._stream = stream
        self.gone = stream is None

    def write(self, text):
        if not self.gone:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._go()
        return len(text)

    def flush(self):
        if not self.gone:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._go()

    def _go(self):
        self.gone = True
        try:
            null = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(null, self._stream.fileno())
            finally:
                os.close(null)
        except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
            pass

    def __getattr__(self, name):
        return getattr(self._stream, name)


#: Seconds a stage of ``isojax match`` runs before a progress line says what it is doing.
PROGRESS_DELAY = 2.0
_STAGE_LABELS = {
    "load": "loading and checking the meshes",
    "diameter": "maximum geodesic distance (Dijkstra)",
    "sampling": "sampling the base vertices",
    "base_geodesics": "geodesics between the bases (Dijkstra)",
    "spectral": "spectral embedding and sign flips",
    "assignment": "initial matching (Hungarian)",
    "greedy": "greedy refinement",
    "orientation": "orientation check",
    "hypotheses": "hypotheses at r and r/2 (spectral embedding, sign flips, Hungarian, greedy)",
    "spectra": "Laplace-Beltrami spectra",
    "vertex_refinement": "vertex-level refinement (Dijkstra)",
    "dense": "dense map (trilateration, local ZoomOut)",
    "choice": "choosing among the hypotheses",
    "exact": "exact-isometry check",
    "result": "the result",
    "ground_truth": "scoring against the ground truth",
}


class _Progress:
    """Progress lines on stderr for the slow stages of a run: ``isojax: <stage>...`` once a stage has run for
    `PROGRESS_DELAY` seconds (from a timer thread, so it may come late while Dijkstra holds the GIL), then
    ``isojax: <stage>: done in T s``. Quick stages print nothing; so does a disabled one (``-q``)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._lock = threading.Lock()
        self._started: dict[str, tuple[float, threading.Timer | None]] = {}
        self._announced: set[str] = set()

    def __call__(self, event: str, name: str) -> None:
        if not self.enabled:
            return
        if event == "start":
            timer = threading.Timer(PROGRESS_DELAY, self._announce, args=(name,))
            timer.daemon = True
            self._started[name] = (time.perf_counter(), timer)
            timer.start()
            return
        t0, timer = self._started.pop(name, (None, None))
        if timer is not None:
            timer.cancel()
        with self._lock:
            announced = name in self._announced
            self._announced.discard(name)
        if t0 is not None and event == "end" and (announced or time.perf_counter() - t0 >= PROGRESS_DELAY):
            print(f"isojax: {_STAGE_LABELS.get(name, name)}: done in {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr, flush=True)

    def _announce(self, name: str) -> None:
        with self._lock:
            if name not in self._started:
                return
            self._announced.add(name)
        print(f"isojax: {_STAGE_LABELS.get(name, name)}...", file=sys.stderr, flush=True)

    def stop(self) -> None:
        for _, timer in self._started.values():
            if timer is not None:
                timer.cancel()
        self._started.clear()


def _inputs(args: argparse.Namespace) -> dict:
    """``{label: path}`` of every file or folder the command reads, which no output may replace."""
    from .eval.groundtruth import ground_truth_files

    named = {"the source mesh": "source", "the target mesh": "target", "the dataset folder": "dataset",
             "the pairs file": "pairs"}
    inputs = {label: getattr(args, attr) for label, attr in named.items() if getattr(args, attr, None)}
    files = ground_truth_files(getattr(args, "ground_truth", None))
    for i, f in enumerate(files):
        inputs["the ground-truth file" + ("" if len(files) == 1 else (" (source)", " (target)")[i])] = f
    return inputs


#: Environment variables that choose JAX's backend; when one is set, `main` starts the backend before any work.
_JAX_PLATFORM_VARS = ("JAX_PLATFORMS", "JAX_PLATFORM_NAME")


def _check_jax_platform() -> None:
    chosen = [(v, os.environ[v]) for v in _JAX_PLATFORM_VARS if os.environ.get(v, "").strip()]
    if not chosen:
        return
    import jax

    try:
        jax.devices()
    except Exception as e:  # noqa: BLE001 - JAX raises RuntimeError, or a bare AssertionError for a missing plugin
        var, value = chosen[0]
        reason = _one_line(e)[:160] or type(e).__name__
        raise CliError(f"{var}={value}: JAX cannot start that backend ({reason}); unset {var} or set it to cpu, or "
                       "install JAX for that device (e.g. pip install 'jax[cuda12]')") from None


def _is_jax_backend_error(e: BaseException) -> bool:
    return isinstance(e, RuntimeError) and "Unable to initialize backend" in str(e)


def main(argv: list[str] | None = None) -> int:
    """Runs ``isojax`` with ``argv`` (default: ``sys.argv[1:]``) and returns the exit status: 0, 2 (bad input), 1 (a
    bug) or 128 + N (stopped by signal N)."""
    commits = _files.commit_count()
    out, err = sys.stdout, sys.stderr
    with _Signals() as signals:  # first: a Ctrl-C during anything below, imports included, is already ours
        try:
            _active_signals.append(signals)
            sys.stdout, sys.stderr = _QuietPipe(out), _QuietPipe(err)
            return _main(argv, signals, commits)
        except KeyboardInterrupt as e:  # one that arrived outside _main's own handling
            return _interrupted(signals, getattr(e, "signum", None), commits)
        finally:
            signals.hold()
            if signals in _active_signals:
                _active_signals.remove(signals)
            for stream in (sys.stdout, sys.stderr):
                if isinstance(stream, _QuietPipe):
                    stream.flush()
            sys.stdout, sys.stderr = out, err


def _interrupted(signals: _Signals, signum: int | None, commits: int) -> int:
    signals.hold()
    _files.remove_temporaries()
    signum = signum or signals.received or signal.SIGINT
    written = "after writing its output" if _files.commit_count() > commits else "before writing anything"
    print(f"isojax: interrupted by {signal.Signals(signum).name} {written}", file=sys.stderr)
    return 128 + int(signum)


def _main(argv, signals: _Signals, commits: int) -> int:
    progress = _Progress(enabled=False)

    def on_stage(event: str, name: str) -> None:
        if event != "error":
            signals.check()
        progress(event, name)

    try:
        signals.check()  # one that arrived while the handlers were being installed
        from ._timing import stage_listener

        argv = sys.argv[1:] if argv is None else [os.fspath(a) for a in argv]
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as e:  # --help or --version
            return 0 if e.code is None else e.code if isinstance(e.code, int) else 2
        progress.enabled = args.command == "match" and not args.quiet
        with warnings.catch_warnings(record=True) as caught, stage_listener(on_stage), _files.protect(_inputs(args)):
            _check_jax_platform()
            status = args.run(args)
            signals.check()  # a signal that library code swallowed still counts
    except _UsageError as e:
        command = next((a for a in argv if a in ("match", "demo", "evaluate")), None)
        prog = f"isojax {command}" if e.prog == "isojax" and command else e.prog
        print(f"isojax: error: {_one_line(e)}; see '{prog} --help'", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Interrupted, or a Ctrl-C before our handler existed
        return _interrupted(signals, getattr(e, "signum", None), commits)
    except BaseException as e:
        if signals.received is not None:  # the signal surfaced as another exception (e.g. a failed import)
            return _interrupted(signals, None, commits)
        if isinstance(e, (IsojaxError, CliError)):
            print(f"isojax: error: {_one_line(e)}", file=sys.stderr)
            return 2
        if isinstance(e, OSError):
            where = f"{e.filename}: " if e.filename else ""
            print(f"isojax: error: {_one_line(where + (e.strerror or str(e)))}", file=sys.stderr)
            return 2
        if isinstance(e, MemoryError):
            print("isojax: error: out of memory; use fewer bases (a larger --radius or a smaller --n-bases) or smaller "
                  "meshes", file=sys.stderr)
            return 2
        if _is_jax_backend_error(e):
            print(f"isojax: error: JAX cannot start its backend ({_one_line(e)[:160]}); check JAX_PLATFORMS and the "
                  "installed JAX (unset JAX_PLATFORMS or set it to cpu)", file=sys.stderr)
            return 2
        if not isinstance(e, Exception):  # SystemExit and the like
            raise
        traceback.print_exc()
        print("isojax: internal error (a bug in isojax); please report it with the command line above",
              file=sys.stderr)
        return 1
    finally:
        progress.stop()
    seen = set()
    for w in caught:
        msg = _one_line(w.message)
        if msg not in seen:
            seen.add(msg)
            print(f"isojax: warning: {msg}", file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
