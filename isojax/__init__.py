"""isojax: isometry-driven greedy shape correspondence (Sahillioglu & Yemez, CVPR 2010) on JAX.

    geometry/  mesh -> geodesics -> base vertices (and spectra, orientation)      shapes, shared by both methods
    stages/    spectral embedding -> sign flips -> assignment -> greedy (Sec. 4-5)   the paper's kernels, both methods
    paper/     the paper's method exactly (MatchConfig.paper())
    tracked/   the default: hypotheses coarse to fine, a dense map, the choice
    soft/      the differentiable branch;   eval/  scoring, datasets, the honest protocol, peers
    pipeline (match), many (match_many), cli, demo, viz: above them all

`match` runs a method on one pair, `match_many` many pairs at once; the names below are what a user needs, and every
other name is reachable from its module (`isojax.stages.greedy.greedy`, `isojax.geometry.orientation`,
`isojax.eval.metrics`, ...). Names are imported on first use, so ``import isojax`` (and ``isojax --help``) does not
load JAX until a JAX stage is asked for.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.2.0"

# name -> the module that defines it
_EXPORTS = {
    # the method
    "match": "pipeline",
    "match_many": "many",
    "prepare": "pipeline",
    "MatchConfig": "config",
    "TrackedOptions": "config",
    "MatchResult": "result",
    "load_result": "result",
    # its stages
    "Mesh": "geometry.mesh",
    "load_mesh": "geometry.mesh",
    "MeshGeodesics": "geometry.geodesics",
    "Bases": "geometry.sampling",
    "sample_bases": "geometry.sampling",
    "spectral_embedding": "stages.embedding",
    "align_signs": "stages.signflip",
    "hungarian": "stages.assignment",
    "d_iso": "stages.cost",
    "v_iso": "stages.cost",
    # padded pairs and the fused jitted stages (vmap them for a batch)
    "pad_pair": "stages.batch",
    "spectral_stage": "stages.batch",
    "refine_stage": "stages.batch",
    # a new process reads the kernels' traced programs instead of tracing them (the CLI turns it on)
    "enable_kernel_cache": "_kernels",
    # errors
    "IsojaxError": "errors",
    "MeshError": "errors",
    "ConfigError": "errors",
    "GroundTruthError": "errors",
    "IsojaxWarning": "errors",
    # the differentiable branch: soft D_iso on couplings and its annealed solver
    "soft_d_iso": "soft.solver",
    "soft_match": "soft.solver",
    # evaluation
    "open_dataset": "eval.datasets",
    "run_evaluation": "eval.evaluation",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'isojax' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # what type checkers and IDEs see
    from .config import MatchConfig as MatchConfig
    from .config import TrackedOptions as TrackedOptions
    from .errors import ConfigError as ConfigError
    from .errors import GroundTruthError as GroundTruthError
    from .errors import IsojaxError as IsojaxError
    from .errors import IsojaxWarning as IsojaxWarning
    from .errors import MeshError as MeshError
    from .eval.datasets import open_dataset as open_dataset
    from .eval.evaluation import run_evaluation as run_evaluation
    from .geometry.geodesics import MeshGeodesics as MeshGeodesics
    from .geometry.mesh import Mesh as Mesh
    from .geometry.mesh import load_mesh as load_mesh
    from .geometry.sampling import Bases as Bases
    from .geometry.sampling import sample_bases as sample_bases
    from .many import match_many as match_many
    from .pipeline import match as match
    from .pipeline import prepare as prepare
    from .result import MatchResult as MatchResult
    from .result import load_result as load_result
    from .soft.solver import soft_d_iso as soft_d_iso
    from .soft.solver import soft_match as soft_match
    from .stages.assignment import hungarian as hungarian
    from .stages.batch import pad_pair as pad_pair
    from .stages.batch import refine_stage as refine_stage
    from .stages.batch import spectral_stage as spectral_stage
    from .stages.cost import d_iso as d_iso
    from .stages.cost import v_iso as v_iso
    from .stages.embedding import spectral_embedding as spectral_embedding
    from .stages.signflip import align_signs as align_signs
