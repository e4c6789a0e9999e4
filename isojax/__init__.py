"""isojax: isometry-driven greedy shape correspondence (Sahillioglu & Yemez, CVPR 2010) on JAX.

    mesh -> geodesics -> base vertices -> spectral embedding -> sign flips -> assignment -> greedy -> orientation

`match` runs the whole method on one pair, `match_many` many pairs at once; the names below are what a user needs,
and every other name is reachable from its module (`isojax.greedy.greedy`, `isojax.orientation`, `isojax.eval.metrics`,
...). Names are imported on first use, so ``import isojax`` (and ``isojax --help``) does not load JAX until a JAX stage
is asked for.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

# name -> the module that defines it
_EXPORTS = {
    # the method
    "match": "pipeline",
    "match_many": "many",
    "prepare": "pipeline",
    "MatchConfig": "config",
    "MatchResult": "result",
    "load_result": "result",
    # its stages
    "Mesh": "mesh",
    "load_mesh": "mesh",
    "MeshGeodesics": "geodesics",
    "Bases": "sampling",
    "sample_bases": "sampling",
    "spectral_embedding": "embedding",
    "align_signs": "signflip",
    "hungarian": "assignment",
    "d_iso": "cost",
    "v_iso": "cost",
    # padded pairs and the fused jitted stages (vmap them for a batch)
    "pad_pair": "batch",
    "spectral_stage": "batch",
    "refine_stage": "batch",
    # errors
    "IsojaxError": "errors",
    "MeshError": "errors",
    "ConfigError": "errors",
    "GroundTruthError": "errors",
    # the differentiable branch: soft D_iso on couplings and its annealed solver
    "soft_d_iso": "soft",
    "soft_match": "soft",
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
    from .assignment import hungarian as hungarian
    from .batch import pad_pair as pad_pair
    from .batch import refine_stage as refine_stage
    from .batch import spectral_stage as spectral_stage
    from .config import MatchConfig as MatchConfig
    from .cost import d_iso as d_iso
    from .cost import v_iso as v_iso
    from .embedding import spectral_embedding as spectral_embedding
    from .errors import ConfigError as ConfigError
    from .errors import GroundTruthError as GroundTruthError
    from .errors import IsojaxError as IsojaxError
    from .errors import MeshError as MeshError
    from .eval.datasets import open_dataset as open_dataset
    from .eval.evaluation import run_evaluation as run_evaluation
    from .geodesics import MeshGeodesics as MeshGeodesics
    from .many import match_many as match_many
    from .mesh import Mesh as Mesh
    from .mesh import load_mesh as load_mesh
    from .pipeline import match as match
    from .pipeline import prepare as prepare
    from .result import MatchResult as MatchResult
    from .result import load_result as load_result
    from .sampling import Bases as Bases
    from .sampling import sample_bases as sample_bases
    from .signflip import align_signs as align_signs
    from .soft import soft_d_iso as soft_d_iso
    from .soft import soft_match as soft_match
