"""isojax: isometry-driven greedy shape correspondence (Sahillioglu & Yemez, CVPR 2010) on JAX.

    mesh -> geodesics -> base vertices -> spectral embedding -> sign flips -> assignment -> greedy -> measures

`match` runs the whole method; every stage is public.
"""

from .assignment import combined_cost as combined_cost
from .assignment import hungarian as hungarian
from .assignment import l2_cost as l2_cost
from .assignment import linear_assignment as linear_assignment
from .assignment import patch_curvature as patch_curvature
from .config import MatchConfig as MatchConfig
from .cost import IsometryMeasures as IsometryMeasures
from .cost import d_iso as d_iso
from .cost import isometry_measures as isometry_measures
from .cost import v_iso as v_iso
from .datasets import Dataset as Dataset
from .datasets import Pair as Pair
from .datasets import open_dataset as open_dataset
from .embedding import Embedding as Embedding
from .embedding import gaussian_affinity as gaussian_affinity
from .embedding import spectral_embedding as spectral_embedding
from .errors import ComponentError as ComponentError
from .errors import ConfigError as ConfigError
from .errors import GroundTruthError as GroundTruthError
from .errors import IsojaxError as IsojaxError
from .errors import MeshError as MeshError
from .errors import MeshFileError as MeshFileError
from .errors import NonManifoldError as NonManifoldError
from .evaluation import run_evaluation as run_evaluation
from .evaluation import score_map as score_map
from .geodesics import MeshGeodesics as MeshGeodesics
from .geodesics import geodesic_distances as geodesic_distances
from .greedy import GreedyResult as GreedyResult
from .greedy import base_neighbors as base_neighbors
from .greedy import greedy as greedy
from .groundtruth import VertexMap as VertexMap
from .groundtruth import identity_map as identity_map
from .groundtruth import load_pairs_file as load_pairs_file
from .groundtruth import load_vts_pair as load_vts_pair
from .groundtruth import true_images as true_images
from .groundtruth import truth_distances as truth_distances
from .mesh import Mesh as Mesh
from .mesh import edge_graph as edge_graph
from .mesh import load_mesh as load_mesh
from .metrics import Frames as Frames
from .metrics import GroundTruthMeasures as GroundTruthMeasures
from .metrics import ground_truth_measures as ground_truth_measures
from .metrics import oracle_perm as oracle_perm
from .metrics import orientation_agreement as orientation_agreement
from .metrics import princeton_curve as princeton_curve
from .metrics import tangent_directions as tangent_directions
from .peers import PeerResult as PeerResult
from .peers import run_peer as run_peer
from .pipeline import MatchResult as MatchResult
from .pipeline import match as match
from .pipeline import prepare as prepare
from .pipeline import refine_stage as refine_stage
from .pipeline import spectral_stage as spectral_stage
from .protocol import shuffle_and_move as shuffle_and_move
from .sampling import Bases as Bases
from .sampling import bases_for_count as bases_for_count
from .sampling import sample_bases as sample_bases
from .signflip import SignFlipResult as SignFlipResult
from .signflip import align_signs as align_signs
from .signflip import sign_flip_scores as sign_flip_scores
from .signflip import sign_patterns as sign_patterns

__version__ = "0.1.0"

# The differentiable branch: soft D_iso on couplings, the annealed solver, base distances differentiable in the
# vertices. (Kept below the version as one block so it merges with the package's own imports untouched.)
from .soft import SoftMatchResult as SoftMatchResult  # noqa: E402
from .soft import soft_d_iso as soft_d_iso  # noqa: E402
from .soft import soft_init as soft_init  # noqa: E402
from .soft import soft_match as soft_match  # noqa: E402
from .soft import soft_refine as soft_refine  # noqa: E402
from .soft import soft_v_iso as soft_v_iso  # noqa: E402
from .soft import spectral_cost as spectral_cost  # noqa: E402
from .soft_paths import TreePaths as TreePaths  # noqa: E402
from .soft_paths import tree_paths as tree_paths  # noqa: E402
