"""The ``isojax`` commands: ``match`` (two meshes), ``demo`` (the built-in pair) and ``evaluate`` (a dataset), each a
thin layer over the public functions a notebook calls. Inputs are checked before any costly stage; the JSON result is
written atomically, only as a regular file and never onto an input (`isojax._files.check_output`).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

from .. import _files
from .._files import atomic_write, json_text
from ..config import MatchConfig
from .parser import config_from
from .runtime import CliError, checkpoint
from .summary import format_summary

__all__ = ["match", "demo", "evaluate", "inputs", "compile_cache_dir", "CACHE_ENV"]


#: Set to 0 (or "off") to run without JAX's persistent compilation cache.
CACHE_ENV = "ISOJAX_COMPILE_CACHE"


def compile_cache_dir() -> Path:
    """The per-user folder of compiled kernels: ``$XDG_CACHE_HOME/isojax/jax`` (default ``~/.cache/isojax/jax``)."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "isojax" / "jax"


def _enable_compile_cache() -> None:
    """Turn on JAX's persistent compilation cache for this command (the library itself never does).

    A second run of a command then loads its kernels from disk instead of compiling them (about 1 s of a cold start),
    and their traced programs instead of tracing them again (`isojax._kernels`: about 2 s).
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
    from isojax import _kernels

    _kernels.enable_kernel_cache(folder.parent / "kernels")


def match(args: argparse.Namespace) -> int:
    import isojax
    import isojax.pipeline  # noqa: F401 - JAX and the stages load here, before any stage is timed
    from isojax._timing import StageTimer
    from isojax.eval.groundtruth import parse_ground_truth

    config = config_from(args)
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
        if args.keep_runner_up:
            r = result.runner_up_map
            d["runner_up_map"] = [-1] * geo_src.mesh.n_input_vertices if r is None else r.tolist()
        if export is not None:
            _export(result, geo_src.mesh, geo_tgt.mesh, export)
        out.write(d)
    if result.ambiguous:
        c = result.tracked.choice
        print(f"isojax: warning: {args.source} -> {args.target}: the pick may be a symmetric flip (its curvature "
              f"disagreement is {c['ambiguity']:.2f} x the shapes' own spread, at or above "
              f"{config.tracked.ambiguity_threshold:g}); check the map"
              + (", or try runner_up_map" if args.keep_runner_up else ", or rerun with --dense --keep-runner-up to "
                 "get the runner-up's map"), file=sys.stderr)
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
    if getattr(args, "keep_runner_up", False) and not getattr(args, "dense", False):
        raise CliError("--keep-runner-up writes the runner-up's dense map beside the winner's; add --dense")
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


def demo(args: argparse.Namespace) -> int:
    import isojax
    from isojax.demo import make_demo_pair

    config = config_from(args)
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
            from isojax.geometry.mesh import load_mesh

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


def evaluate(args: argparse.Namespace) -> int:
    from isojax.eval.evaluation import Interrupted, run_evaluation

    _enable_compile_cache()
    config = config_from(args)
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
            checkpoint()  # a signal that library code swallowed still stops the run before the file appears
            atomic_write(self.path, json_text(obj))

    def __exit__(self, *exc):
        return False




def inputs(args: argparse.Namespace) -> dict:
    """``{label: path}`` of every file or folder the command reads, which no output may replace."""
    from ..eval.groundtruth import ground_truth_files

    named = {"the source mesh": "source", "the target mesh": "target", "the dataset folder": "dataset",
             "the pairs file": "pairs"}
    inputs = {label: getattr(args, attr) for label, attr in named.items() if getattr(args, attr, None)}
    files = ground_truth_files(getattr(args, "ground_truth", None))
    for i, f in enumerate(files):
        inputs["the ground-truth file" + ("" if len(files) == 1 else (" (source)", " (target)")[i])] = f
    return inputs


#: Environment variables that choose JAX's backend; when one is set, `main` starts the backend before any work.
