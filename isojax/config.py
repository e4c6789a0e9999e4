"""The one frozen options object of the pipeline, with the paper's defaults.

`MatchConfig` is read by every stage of `isojax.match`; the CLI builds one from its flags.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from .errors import ConfigError

__all__ = ["MatchConfig"]

Sampling = Literal["random", "lowest", "fps"]
AssignmentCost = Literal["l2", "l2+curvature"]
AssignmentSolver = Literal["scipy", "jax"]
Greedy = Literal["sequential", "batched", "off"]
Moves = Literal["paper", "swap"]
Flips = Literal["paper", "orientation"]


@dataclasses.dataclass(frozen=True)
class MatchConfig:
    """Options of `isojax.match`. The defaults are the paper's method (Sec. 3-5, K = 6, r = 0.1, L2 cost, sequential
    greedy), with the next base drawn at random among the unmarked vertices (seeded): the paper picks it
    "arbitrarily"; ``sampling="lowest"`` is its reproducible reading that depends on the vertex order.

    Attributes:
      radius: patch radius r as a fraction of the shape's maximum geodesic distance (Sec. 3; the paper: about 0.1,
        giving about 50 bases on a human). Ignored when ``n_bases`` is set.
      n_bases: alternative to ``radius``: search the radius that gives about this many bases on the source; the
        target is then sampled with the same radius, as the paper does.
      sampling: rule for the next base among the unmarked vertices: ``"random"`` (seeded, the default), ``"lowest"``
        (lowest vertex index: the paper's reproducible protocol) or ``"fps"`` (farthest from the bases chosen so far).
      seed: seed of the random sampling rule (the target uses ``seed + 1`` so both shapes are sampled independently).
      k: dimension K of the spectral domain (Sec. 4; the paper: 6). 2^K sign patterns are searched.
      sigma: width of the Gaussian geodesic affinity exp(-d^2 / (2 sigma^2)) on normalised distances (the paper: 1).
      assignment_cost: the initial matching's edge weights: ``"l2"`` (the paper's L2 in the spectral domain) or
        ``"l2+curvature"`` (w1 L2 + w2 kappa, Sec. 7). (D_iso, the isometry cost the greedy minimises, is not an
        option.)
      curvature_weights: (w1, w2) for ``"l2+curvature"`` (the paper: 0.5, 0.5).
      assignment_solver: ``"scipy"`` (`scipy.optimize.linear_sum_assignment`) or ``"jax"`` (optax's jit-able
        Hungarian); both give the same matching.
      greedy: ``"sequential"`` (the paper's traversal), ``"batched"`` (all proposals at once, a conflict-free subset
        accepted per round) or ``"off"``.
      moves: ``"paper"``: exactly the pseudocode of Sec. 5.2 (s_i takes t_c if that lowers v_iso, then s_i^+ takes
        t_j if that lowers its v_iso; if the second test fails, two sources share t_c). ``"swap"``: the same
        candidate, but s_i and s_i^+ exchange targets only if the exchange as a whole lowers D_iso, so the map stays
        injective.
      flips: ``"paper"``: the sign pattern with the lowest L is used (Sec. 4). ``"orientation"``: the
        ``flip_candidates`` lowest-L patterns are each taken through assignment and greedy, and the first (lowest L)
        whose map keeps the surface's orientation is kept: a left/right mirror flip reverses it.
      flip_candidates: how many sign patterns ``"orientation"`` tries.
      neighbor_factor: base neighbors eta(b) are the other bases within ``neighbor_factor * r`` (2: patches touch);
        see `neighbor_cutoff`.
      max_neighbors: at most this many nearest neighbors per base are kept (a static array size).
      max_ties: at most this many most-voted candidates are compared by v_iso when votes tie.
      max_sweeps: cap on greedy sweeps (rounds in batched mode). The paper never needed more than 7.
      tol: a move is accepted only if it lowers v_iso by more than this (normalised distance units).
      sign_chunk: sign patterns scored at once; bounds the memory of the sign-flip search (chunk x n x m floats).
      largest_component: keep the largest connected component of a mesh instead of rejecting it.
      allow_nonmanifold: proceed (with a warning) on meshes with non-manifold edges.
    """

    radius: float = 0.1
    n_bases: int | None = None
    sampling: Sampling = "random"
    seed: int = 0
    k: int = 6
    sigma: float = 1.0
    assignment_cost: AssignmentCost = "l2"
    curvature_weights: tuple[float, float] = (0.5, 0.5)
    assignment_solver: AssignmentSolver = "scipy"
    greedy: Greedy = "sequential"
    moves: Moves = "paper"
    flips: Flips = "paper"
    flip_candidates: int = 4
    neighbor_factor: float = 2.0
    max_neighbors: int = 24
    max_ties: int = 8
    max_sweeps: int = 20
    tol: float = 1e-7
    sign_chunk: int = 8
    largest_component: bool = False
    allow_nonmanifold: bool = False

    def __post_init__(self):
        def check(ok: bool, msg: str):
            if not ok:
                raise ConfigError(msg)

        check(0.0 < float(self.radius) < 1.0, f"radius={self.radius} must be in (0, 1): a fraction of the maximum "
              "geodesic distance (the paper uses about 0.1)")
        check(self.n_bases is None or int(self.n_bases) >= 3,
              f"n_bases={self.n_bases} must be at least 3 (the paper uses about 50)")
        check(self.sampling in ("random", "lowest", "fps"),
              f"sampling={self.sampling!r} must be 'random', 'lowest' or 'fps'")
        check(1 <= int(self.k) <= 12, f"k={self.k} must be in 1..12 (2^k sign patterns are searched; the paper uses 6)")
        check(float(self.sigma) > 0, f"sigma={self.sigma} must be positive")
        check(self.assignment_cost in ("l2", "l2+curvature"),
              f"assignment_cost={self.assignment_cost!r} must be 'l2' or 'l2+curvature'")
        check(len(self.curvature_weights) == 2 and min(self.curvature_weights) >= 0,
              f"curvature_weights={self.curvature_weights} must be two non-negative weights (w1, w2)")
        check(self.assignment_solver in ("scipy", "jax"),
              f"assignment_solver={self.assignment_solver!r} must be 'scipy' or 'jax'")
        check(self.greedy in ("sequential", "batched", "off"),
              f"greedy={self.greedy!r} must be 'sequential', 'batched' or 'off'")
        check(self.moves in ("paper", "swap"), f"moves={self.moves!r} must be 'paper' or 'swap'")
        check(self.flips in ("paper", "orientation"), f"flips={self.flips!r} must be 'paper' or 'orientation'")
        check(1 <= int(self.flip_candidates) <= 2 ** int(self.k),
              f"flip_candidates={self.flip_candidates} must be in 1..2^k")
        check(float(self.neighbor_factor) > 1.0, f"neighbor_factor={self.neighbor_factor} must exceed 1 (bases are at "
              "least r apart, so a smaller factor leaves every base without neighbors)")
        check(int(self.max_neighbors) >= 1, f"max_neighbors={self.max_neighbors} must be at least 1")
        check(int(self.max_ties) >= 1, f"max_ties={self.max_ties} must be at least 1")
        check(int(self.max_sweeps) >= 1, f"max_sweeps={self.max_sweeps} must be at least 1")
        check(float(self.tol) >= 0, f"tol={self.tol} must be non-negative")
        check(int(self.sign_chunk) >= 1, f"sign_chunk={self.sign_chunk} must be at least 1")

    def replace(self, **changes) -> MatchConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def neighbor_cutoff(self, radius: float) -> float:
        """The base-neighbor radius for patch radius ``radius``: ``neighbor_factor * radius`` (normalised)."""
        return float(self.neighbor_factor) * float(radius)

    @classmethod
    def paper(cls, **changes) -> MatchConfig:
        """The paper's method exactly (Sec. 3-5), with optional changes (e.g. ``radius=0.05``)."""
        return cls(**changes)
