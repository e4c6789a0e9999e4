"""The ``isojax`` argument parser: subcommands ``match``, ``demo`` and ``evaluate``.

Every matching flag sets one `MatchConfig` field and a flag left out is not passed at all (``default=SUPPRESS``), so
the defaults live in `MatchConfig` alone. A usage error raises `UsageError` (one line), never argparse's usage text.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing

from .. import config as _config_module
from ..config import MatchConfig

__all__ = ["build_parser", "config_from", "UsageError", "COMMANDS"]

#: The subcommands, each run by the function of the same name in `isojax.cli.commands`.
COMMANDS = ("match", "demo", "evaluate")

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


class UsageError(Exception):
    """A bad command line, as argparse words it (one line); ``prog`` names the (sub)command whose --help helps."""

    def __init__(self, message: str, prog: str):
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    """argparse, except that a usage error raises `UsageError` instead of printing the usage and exiting: `main`
    prints it as one ``isojax: error:`` line."""

    def error(self, message):
        raise UsageError(message, self.prog)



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
        "assignment_solver": "initial matchings' solver: SciPy's, or optax's jit-able Hungarian (both minimum-cost)",
    }
    for field, text in helps.items():
        if field in fields:
            p.add_argument(f"--{field.replace('_', '-')}", dest=field, choices=_CHOICES[field], default=S,
                           help=f"{text} {_default(field)}")
    if "strict" in fields:
        p.add_argument(
            "--strict",
            dest="strict",
            action="store_true",
            default=S,
            help="refuse a mesh with any defect (non-manifold edges or vertices, unreferenced or duplicate vertices, "
                 "degenerate faces, inconsistent winding, several components) instead of repairing it with a warning",
        )
    if "largest_component" in fields:
        p.add_argument(
            "--largest-component",
            dest="largest_component",
            action="store_true",
            default=S,
            help="with --strict: keep the largest connected component instead of refusing the mesh (the default "
                 "repair does so anyway)",
        )
    if "allow_nonmanifold" in fields:
        p.add_argument(
            "--allow-nonmanifold",
            dest="allow_nonmanifold",
            action="store_true",
            default=S,
            help="with --strict: proceed (with a warning) on meshes with edges shared by more than two faces (the "
                 "default repair drops the faces that make them so)",
        )


def build_parser() -> argparse.ArgumentParser:
    """The ``isojax`` argument parser (subcommands ``match`` and ``demo``)."""
    from .. import __version__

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
    m.add_argument("--keep-runner-up", action="store_true", help="with --dense, add \"runner_up_map\": the dense map "
                   "of the hypothesis the choice ranked second (-1 where it has none; the map to try when the pick is "
                   "flagged ambiguous)")
    m.add_argument("--export", default=None, metavar="DIR", help="write DIR/source.ply and DIR/target.ply coloured "
                   "through the dense map (MeshLab, Polyscope) and DIR/pair.png (the default method)")
    m.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    m.set_defaults(run="match")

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
    d.set_defaults(run="demo")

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
    e.set_defaults(run="evaluate")
    return parser


def config_from(args: argparse.Namespace) -> MatchConfig:
    make = MatchConfig.paper if getattr(args, "preset", None) == "paper" else MatchConfig
    return make(**{f: getattr(args, f) for f in _DEFAULTS if hasattr(args, f)})
