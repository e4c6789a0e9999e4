"""The command line: ``isojax match`` and ``isojax demo``, a thin layer over `isojax.match` and `isojax.demo`.

Every matching flag sets one `MatchConfig` field and a flag left out is not passed at all, so the defaults live in
`MatchConfig` alone. Bad input exits with status 2 after one stderr line ``isojax: error: <message>``; a bug exits with
status 1 and a traceback. The JSON result is written atomically: a failed run leaves no file and clobbers none.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import tempfile
import time
import traceback
import typing
import warnings
from pathlib import Path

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
    "assignment_solver": typing.get_args(_config_module.AssignmentSolver),
}
_FLIP_NOTE = "the map reverses orientation: likely a left/right symmetric flip"


class CliError(Exception):
    """Bad input the command line itself finds (an output path that cannot be written)."""


# ---------------------------------------------------------------------------------------------------------------------
# The parser


def _default(field: str) -> str:
    return f"(default: {_DEFAULTS[field]})"


def _add_config_flags(p: argparse.ArgumentParser, fields: tuple[str, ...]) -> None:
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

    parser = argparse.ArgumentParser(
        prog="isojax",
        description="3D shape correspondence by isometry-driven greedy optimization (Sahillioglu & Yemez 2010): "
        "match base vertices of two nearly isometric triangle meshes.",
        epilog="Distances are reported in units of r = patch radius. Exit status: 0 success, 2 bad input, 1 a bug.",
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
    m.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    m.set_defaults(run=_cmd_match)

    d = sub.add_parser(
        "demo",
        help="run the whole method on a built-in generated pair (no files needed)",
        description="Match the two poses of a generated creature (ground truth: identity) and print the measures "
        "before and after greedy.",
    )
    d.add_argument("-o", "--output", default=None, metavar="OUT.json", help="also write the result as JSON")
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
                   "distances: gw, entropic-gw, zoomout (needs pip install 'isojax[peers]')")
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
    return MatchConfig(**{f: getattr(args, f) for f in _DEFAULTS if hasattr(args, f)})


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
    from isojax.eval.groundtruth import parse_ground_truth

    config = _config_from(args)
    with _AtomicJSON(args.output) as out:
        # Load and check both meshes and the ground truth before any costly stage, so bad input fails fast.
        t0 = time.perf_counter()
        geo_src, geo_tgt = isojax.prepare(args.source, args.target, config)
        gt = parse_ground_truth(args.ground_truth, geo_src.mesh.n_input_vertices, geo_tgt.mesh.n_input_vertices)
        t_load = time.perf_counter() - t0
        _enable_compile_cache()
        result = isojax.match(geo_src, geo_tgt, config, ground_truth=gt)
        d = result.to_dict()
        # match() saw loaded meshes, so its "load" stage is ~0; add the loading done above.
        d["timings"]["load"] = d["timings"].get("load", 0.0) + t_load
        d["timings"]["total"] = d["timings"].get("total", 0.0) + t_load
        d = {"source": args.source, "target": args.target, **d}
        out.write(d)
    if not args.quiet:
        n_src, n_tgt = geo_src.mesh.n_vertices, geo_tgt.mesh.n_vertices
        header = f"source {args.source} ({n_src:,} vertices) -> target {args.target} ({n_tgt:,} vertices)"
        print(format_summary(d, header=header))
        if args.output is not None:
            print(f"wrote {args.output}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    import isojax
    from isojax.demo import make_demo_pair

    config = _config_from(args)
    with _AtomicJSON(args.output) as out:
        t0 = time.perf_counter()
        pair = make_demo_pair()
        t_make = time.perf_counter() - t0
        _enable_compile_cache()
        result = isojax.match(
            (pair.source_vertices, pair.faces), (pair.target_vertices, pair.faces), config, ground_truth="identity"
        )
        d = {
            "source": "demo (rest pose)",
            "target": "demo (walk pose)",
            "description": pair.description,
            **result.to_dict(),
        }
        out.write(d)
    print(f"demo: {pair.description} (generated in {t_make:.1f} s)")
    print(format_summary(d))
    if args.output is not None:
        print(f"wrote {args.output}")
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
    n, m = d["n_source_bases"], d["n_target_bases"]
    lines.append(
        f"bases: {n} on the source, {m} on the target, patch radius r = {d['radius']:.4g} of the maximum "
        "geodesic distance"
    )
    lines.append("distances below are in units of r = patch radius (0 = perfect; 1 = off by one patch radius)")
    if d["config"]["greedy"] == "off":
        how = "greedy off"
    else:
        sweeps = f"{d['n_sweeps']} sweep{'s' if d['n_sweeps'] != 1 else ''}"
        how = f"{d['config']['greedy']} greedy, {sweeps}, " + ("converged" if d["converged"] else "not converged")
    lines.append(
        f"  D_iso   (mean isometric distortion, Eq. 1)  {_f(d['d_iso_initial'])} -> {_f(d['d_iso'])}"
        f" after greedy ({how})"
    )
    lines.append(f"  v_iso*  (worst base distortion, Eq. 2)      {_f(d['v_iso_max_initial'])} -> {_f(d['v_iso_max'])}")
    if d["unmatched_source"]:
        lines.append(f"  {len(d['unmatched_source'])} source bases left unmatched (more source than target bases)")
    if d.get("n_shared_targets"):
        lines.append(f"  {d['n_shared_targets']} target bases are each matched by two or more source bases (the "
                     "paper's moves allow it; --moves swap keeps the map one-to-one)")
    o0, o = d["orientation_initial"], d["orientation"]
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
        lines.append(
            f"  floor                     {_f(d['d_ground_floor'])}  (true image to its nearest target "
            "base: the best any base map can reach)"
        )
        if d.get("gt_extension_max", 0.0) > 0:
            lines.append(
                f"  (a partial map: true images of unlisted bases come from listed vertices up to "
                f"{_f(d['gt_extension_max'])} r away)"
            )
    t = d["timings"]
    stages = sorted(((v, k) for k, v in t.items() if k not in ("total", "compile")), reverse=True)[:3]
    total = t.get("total", sum(t.values()))
    compiled = f", of which compiling {t['compile']:.2f} s" if t.get("compile", 0) >= 0.005 else ""
    lines.append(f"time: {total:.2f} s total{compiled}; " + ", ".join(f"{k} {v:.2f} s" for v, k in stages))
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------------------
# Atomic JSON output


class _AtomicJSON:
    """Writes one JSON document to ``path`` atomically (`isojax._files.atomic_write`).

    The destination is checked on entry (its folder exists and takes a new file), so an unwritable path fails before
    any work; a failed run leaves an existing ``path`` as it was. ``path=None`` writes nothing.
    """

    def __init__(self, path):
        self.path = None if path is None else Path(path)

    def __enter__(self):
        if self.path is None:
            return self
        parent = self.path.parent
        if not parent.is_dir():
            raise CliError(
                f"{self.path}: the output directory {parent} does not exist; create it or choose another -o path"
            )
        if self.path.is_dir():
            raise CliError(f"{self.path}: is a directory; pass a file name for -o, e.g. {self.path / 'result.json'}")
        try:
            with tempfile.TemporaryFile(dir=parent):
                pass
        except OSError as e:
            raise CliError(f"{self.path}: cannot write in {parent} ({e.strerror}); choose another -o path") from None
        return self

    def write(self, obj) -> None:
        if self.path is not None:
            atomic_write(self.path, json_text(obj))

    def __exit__(self, *exc):
        return False


# ---------------------------------------------------------------------------------------------------------------------
# Entry point


def _one_line(msg: str) -> str:
    return " ".join(str(msg).split())


def main(argv: list[str] | None = None) -> int:
    """Runs ``isojax`` with ``argv`` (default: ``sys.argv[1:]``) and returns the exit status: 0, 2 (bad input) or 1."""
    parser = build_parser()
    try:
        args = parser.parse_args(None if argv is None else [os.fspath(a) for a in argv])
    except SystemExit as e:  # --help, --version, or a usage error (status 2, argparse's own message)
        return 0 if e.code is None else e.code if isinstance(e.code, int) else 2
    with warnings.catch_warnings(record=True) as caught:
        try:
            status = args.run(args)
        except (IsojaxError, CliError) as e:
            print(f"isojax: error: {_one_line(e)}", file=sys.stderr)
            return 2
        except OSError as e:
            where = f"{e.filename}: " if e.filename else ""
            print(f"isojax: error: {_one_line(where + (e.strerror or str(e)))}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("isojax: interrupted", file=sys.stderr)
            return 130
        except Exception:
            traceback.print_exc()
            print(
                "isojax: internal error (a bug in isojax); please report it with the command line above",
                file=sys.stderr,
            )
            return 1
    seen = set()
    for w in caught:
        msg = _one_line(w.message)
        if msg not in seen:
            seen.add(msg)
            print(f"isojax: warning: {msg}", file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
