"""The differentiable branch: the paper's D_iso (Eq. 1) on soft correspondences, and an annealed solver for it.

A soft correspondence is a coupling ``P`` ``[n, m]`` (rows: source bases, columns: target bases) whose real block is
doubly stochastic with slack: every base of the smaller side sends mass 1, every base of the larger side receives at
most 1. `soft_d_iso` is the expected distortion under ``P``; `soft_match` minimises it by entropic mirror descent
(softassign) with an epsilon schedule and hands back the coupling, its rounded map and the hard D_iso of that map.
"""

from __future__ import annotations

import functools
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError
from ..stages.assignment import hungarian, l2_cost
from ..stages.cost import d_iso as _d_iso
from ..stages.embedding import spectral_embedding
from ..stages.greedy import greedy
from ..stages.signflip import sign_flip_scores, sign_patterns

__all__ = [
    "Loss",
    "SoftMatchResult",
    "tensor_product",
    "soft_d_iso",
    "soft_v_iso",
    "spectral_cost",
    "soft_match",
    "soft_init",
    "soft_refine",
    "check_inputs",
]

Loss = Literal["l1", "charbonnier", "thresholds", "l2"]
_LOSSES = ("l1", "charbonnier", "thresholds", "l2")
_STATIC = ("loss", "n_thresholds")
_BLOCK = 2**17  # floats per step of the pairwise (l1, Charbonnier) product


def _masks(n, m, mask_src, mask_tgt):
    ms = jnp.ones(n, bool) if mask_src is None else mask_src
    mt = jnp.ones(m, bool) if mask_tgt is None else mask_tgt
    return ms, mt


def _known(*xs) -> bool:
    """Whether the values are at hand (not traced under jit, vmap or grad), so they can be checked."""
    return not any(isinstance(x, jax.core.Tracer) for x in xs if x is not None)


def check_inputs(D_src, D_tgt, mask_src=None, mask_tgt=None, P=None, loss: str | None = None) -> None:
    """Raise `ConfigError` with a one-line message for inputs the kernels cannot use.

    Shapes and options are always checked; values (finite distances on the real bases) only where they are known,
    i.e. outside jit, vmap and grad: a traced call checks its shapes and trusts its values.
    """
    for name, D in (("D_src", D_src), ("D_tgt", D_tgt)):
        shape = tuple(jnp.shape(D))
        if len(shape) != 2 or shape[0] != shape[1] or shape[0] == 0:
            raise ConfigError(f"{name}: expected a non-empty square [n, n] matrix of base-to-base distances, got "
                              f"shape {shape}; pass e.g. MatchResult.{name}")
    n, m = jnp.shape(D_src)[0], jnp.shape(D_tgt)[0]
    for name, mask, size, of in (("mask_src", mask_src, n, "D_src"), ("mask_tgt", mask_tgt, m, "D_tgt")):
        if mask is not None and tuple(jnp.shape(mask)) != (size,):
            raise ConfigError(f"{name}: shape {tuple(jnp.shape(mask))} does not match the {size} rows of {of}; pass "
                              f"one bool per base, True for real ones")
    if P is not None and tuple(jnp.shape(P)) != (n, m):
        raise ConfigError(f"P: shape {tuple(jnp.shape(P))} does not match [n, m] = [{n}, {m}] of D_src and D_tgt; "
                          f"pass one row per source base and one column per target base")
    if loss is not None and loss not in _LOSSES:
        raise ConfigError(f"loss={loss!r} is not one of {', '.join(map(repr, _LOSSES))}; 'l1' is the paper's")
    for name, D, mask in (("D_src", D_src, mask_src), ("D_tgt", D_tgt, mask_tgt)):
        if _known(D, mask):
            D = np.asarray(D)
            real = np.ones(len(D), bool) if mask is None else np.asarray(mask, bool)
            bad = int(np.sum(~np.isfinite(D[np.ix_(real, real)])))
            if bad:
                raise ConfigError(f"{name}: {bad} distances between real bases are NaN or infinite; distances must "
                                  f"be finite (one connected mesh), and padding must be masked out")


def _clean(P, D_src, D_tgt, ms, mt):
    """Padding gets no weight: zero mass on padded rows and columns, zero distances there (so no NaN leaks in)."""
    P = jnp.where(ms[:, None] & mt[None, :], P, 0.0)
    D_src = jnp.where(ms[:, None] & ms[None, :], D_src, 0.0)
    D_tgt = jnp.where(mt[:, None] & mt[None, :], D_tgt, 0.0)
    return P, D_src, D_tgt


def _abs(x):
    # |x| whose derivative at 0 is 0, the symmetric subgradient (jnp.abs's is 1 there): equal distances, such as the
    # zero diagonals, then pull in no direction and central differences agree.
    return x * jnp.sign(x)


def _elementwise(loss, width):
    if loss == "l1":
        return _abs
    if loss == "charbonnier":
        return lambda x: jnp.sqrt(x * x + width * width) - width
    raise ConfigError(f"loss={loss!r} is not one of {', '.join(map(repr, _LOSSES))}; 'l1' is the paper's")


def _product_pairwise(P, D_src, D_tgt, f):
    # G_ij = sum_kl P_kl f(D_src[i,k] - D_tgt[j,l]) has no low-rank form for |.|. It is summed over one source base k
    # at a time for a block of rows i, so at most _BLOCK floats live at once, never n^2 m^2 (n m^2 at once spills the
    # CPU's caches from about 64 bases on, and is memory nobody needs at 400). The step is rematerialised in the
    # backward pass, so reverse mode stores no n^2 m^2 residuals either.
    n, m = P.shape
    rows = max(1, min(n, _BLOCK // (m * m)))
    n_blocks = -(-n // rows)
    X = jnp.pad(D_src, ((0, n_blocks * rows - n), (0, 0))).reshape(n_blocks, rows, n)

    def block(x):
        @jax.checkpoint
        def term(k):
            return jnp.einsum("ijl,l->ij", f(x[:, k, None, None] - D_tgt[None, :, :]), P[k])

        return jax.lax.fori_loop(0, n, lambda k, G: G + term(k), jnp.zeros((rows, m), P.dtype))

    return jax.lax.map(block, X).reshape(n_blocks * rows, m)[:n]


def _product_square(P, A, B):
    # (a - b)^2 = a^2 + b^2 - 2ab: the Gromov-Wasserstein decomposition, O(n^2 m + n m^2) per channel.
    # A: [c, n, n], B: [c, m, m] channels (one for the squared loss, one per threshold for the surrogate).
    p, q = jnp.sum(P, axis=1), jnp.sum(P, axis=0)
    a2 = jnp.einsum("cik,k->i", A * A, p)
    b2 = jnp.einsum("cjl,l->j", B * B, q)
    return a2[:, None] + b2[None, :] - 2.0 * jnp.einsum("cik,kl,cjl->ij", A, P, B)


def _threshold_channels(D_src, D_tgt, ms, mt, width, n_thresholds):
    # |a - b| = integral over t of (H(a - t) - H(b - t))^2: each threshold t turns both matrices into indicator
    # matrices and the loss into a square loss. With the step H smoothed to a logistic of width w and the integral
    # taken on n_thresholds points, every term has the GW decomposition. The grid reaches 6 w past both ends, so the
    # tails are saturated, and its spacing h must stay below about 2 w: the logistic's Fourier transform makes the
    # ripple of the sum fall like exp(-2 pi^2 w / h).
    # The grid only has to cover the distances; the integral does not depend on where it lies, so its placement
    # carries no gradient.
    dmax = jax.lax.stop_gradient(jnp.maximum(jnp.max(jnp.where(ms[:, None] & ms[None, :], D_src, 0.0)),
                                             jnp.max(jnp.where(mt[:, None] & mt[None, :], D_tgt, 0.0))))
    lo, hi = -6.0 * width, dmax + 6.0 * width
    h = (hi - lo) / n_thresholds
    t = lo + (jnp.arange(n_thresholds, dtype=D_src.dtype) + 0.5) * h
    A = jax.nn.sigmoid((D_src[None] - t[:, None, None]) / width)
    B = jax.nn.sigmoid((D_tgt[None] - t[:, None, None]) / width)
    return jnp.sqrt(h) * A, jnp.sqrt(h) * B


def tensor_product(P, D_src, D_tgt, mask_src=None, mask_tgt=None, *, loss: Loss = "l1", width=0.02,
                   n_thresholds: int = 64) -> jax.Array:
    """``[n, m]`` G_ij = sum_kl P_kl l(D_src[i,k] - D_tgt[j,l]): the loss tensor applied to a coupling.

    For a hard map, G_ij / |M| is v_iso(s_i | t_j) of Eq. (2); for a coupling it is the soft v_iso that `soft_match`
    uses as its linearised cost. Padded rows and columns carry no mass. Args as `soft_d_iso`; not jitted itself
    (the kernels that call it are).
    """
    check_inputs(D_src, D_tgt, mask_src, mask_tgt, P, loss)
    return _tensor_product(P, D_src, D_tgt, mask_src, mask_tgt, loss=loss, width=width, n_thresholds=n_thresholds)


def _tensor_product(P, D_src, D_tgt, mask_src, mask_tgt, *, loss, width, n_thresholds):
    ms, mt = _masks(*P.shape, mask_src, mask_tgt)
    P, D_src, D_tgt = _clean(P, D_src, D_tgt, ms, mt)
    if loss == "l2":
        return _product_square(P, D_src[None], D_tgt[None])
    if loss == "thresholds":
        return _product_square(P, *_threshold_channels(D_src, D_tgt, ms, mt, width, n_thresholds))
    return _product_pairwise(P, D_src, D_tgt, _elementwise(loss, width))


def soft_d_iso(P: jax.Array, D_src: jax.Array, D_tgt: jax.Array, mask_src: jax.Array | None = None,
               mask_tgt: jax.Array | None = None, *, loss: Loss = "l1", width: float | jax.Array = 0.02,
               n_thresholds: int = 64) -> jax.Array:
    """Eq. (1) relaxed: sum_ijkl P_ij P_kl l(D_src[i,k] - D_tgt[j,l]) / (sum P)^2.

    For a (partial) 0/1 map matrix, sum P = |M| and this is exactly `d_iso` with ``loss="l1"``. Any positive
    multiple of P gives the same value.

    Args:
      P: ``[n, m]`` non-negative coupling, rows source bases, columns target bases.
      D_src: ``[n, n]`` normalised geodesic distances between source bases.
      D_tgt: ``[m, m]`` the same between target bases.
      mask_src, mask_tgt: ``[n]``, ``[m]`` bool, False for padding (no weight, whatever P and D hold there).
      loss: the distortion l(x) of x = d(s_i, s_k) - d(t_j, t_l):
        ``"l1"``: |x|, the paper's; O(n^2 m^2) work in steps of at most 2^17 floats (one source base k, a block
          of rows i).
        ``"charbonnier"``: sqrt(x^2 + w^2) - w, a smooth L1 within ``width`` of it; same cost as l1.
        ``"thresholds"``: the integral over thresholds t of (sigma((a - t)/w) - sigma((b - t)/w))^2, which is
          |x| coth(|x| / 2w) - 2w: x^2 / 6w near 0, |x| - 2w far from it, never more than 2w below |x| (see
          `_threshold_channels`); O(n_thresholds (n^2 m + n m^2)) by the Gromov-Wasserstein decomposition.
        ``"l2"``: x^2, through the Gromov-Wasserstein decomposition in O(n^2 m + n m^2).
      width: the surrogates' width w (normalised distance units; traced).
      n_thresholds: threshold grid size of ``"thresholds"`` (static); keep the spacing (max D + 12 w) / n_thresholds
        below 2 w.

    Returns:
      scalar soft D_iso (0 if P has no mass on real bases).

    Raises:
      ConfigError: shapes that do not fit, an unknown loss, or non-finite distances between real bases (values are
        checked only outside jit, vmap and grad).

    Recompiles when n, m, the dtype, whether masks are given, or a static option (loss, n_thresholds) changes.
    """
    check_inputs(D_src, D_tgt, mask_src, mask_tgt, P, loss)
    return _soft_d_iso(P, D_src, D_tgt, mask_src, mask_tgt, loss=loss, width=width, n_thresholds=n_thresholds)


def _weighted(P, D_src, D_tgt, mask_src, mask_tgt, opts):
    ms, mt = _masks(*P.shape, mask_src, mask_tgt)
    P = jnp.where(ms[:, None] & mt[None, :], P, 0.0)
    return P, _tensor_product(P, D_src, D_tgt, ms, mt, **opts)


@functools.partial(jax.jit, static_argnames=_STATIC)
def _soft_d_iso(P, D_src, D_tgt, mask_src, mask_tgt, **opts):
    P, G = _weighted(P, D_src, D_tgt, mask_src, mask_tgt, opts)
    s = jnp.sum(P)
    return jnp.sum(G * P) / jnp.maximum(s * s, jnp.finfo(P.dtype).tiny)


def soft_v_iso(P: jax.Array, D_src: jax.Array, D_tgt: jax.Array, mask_src: jax.Array | None = None,
               mask_tgt: jax.Array | None = None, *, loss: Loss = "l1", width: float | jax.Array = 0.02,
               n_thresholds: int = 64) -> jax.Array:
    """Eq. (2) relaxed, ``[n]``: each source's expected v_iso, sum_j P_ij G_ij / (sum P * sum_j P_ij).

    Its mass-weighted mean is `soft_d_iso`; for a hard map it is `v_iso`. Zero on rows without mass. Args and errors
    as `soft_d_iso`.
    """
    check_inputs(D_src, D_tgt, mask_src, mask_tgt, P, loss)
    return _soft_v_iso(P, D_src, D_tgt, mask_src, mask_tgt, loss=loss, width=width, n_thresholds=n_thresholds)


@functools.partial(jax.jit, static_argnames=_STATIC)
def _soft_v_iso(P, D_src, D_tgt, mask_src, mask_tgt, **opts):
    P, G = _weighted(P, D_src, D_tgt, mask_src, mask_tgt, opts)
    row = jnp.sum(P, axis=1)
    return jnp.sum(G * P, axis=1) / jnp.maximum(row * jnp.sum(P), jnp.finfo(P.dtype).tiny)


@functools.partial(jax.jit, static_argnames=("k", "chunk"))
def spectral_cost(D_src, D_tgt, mask_src=None, mask_tgt=None, *, sigma=1.0, k: int = 6, chunk: int = 8):
    """``[n, m]`` the paper's initial-matching cost (Sec. 4-5.1): L2 between the embeddings, best sign pattern.

    The same embedding and sign search as `isojax.match` with its defaults, for a warm start of `soft_match`.
    Recompiles when n, m, k, chunk or the dtype change.
    """
    ms, mt = _masks(D_src.shape[0], D_tgt.shape[0], mask_src, mask_tgt)
    e_src = spectral_embedding(D_src, ms, sigma=sigma, k=k).coords
    e_tgt = spectral_embedding(D_tgt, mt, sigma=sigma, k=k).coords
    scores = sign_flip_scores(e_src, e_tgt, ms, mt, chunk_size=chunk)
    signs = jnp.asarray(sign_patterns(k), e_src.dtype)[jnp.argmin(scores)]
    return l2_cost(e_src * signs, e_tgt)


# ---------------------------------------------------------------------------------------------------------------------
# The annealed solver


class SoftMatchResult(NamedTuple):
    """Output of `soft_match`. Distances in normalised units (divide by r for Table 1's units).

    Attributes:
      P: ``[n, m]`` the final coupling; rows of real sources sum to 1 when n <= m (columns when n > m), the other
        side's sums are at most 1; zero on padding.
      perm: ``[n]`` int32, the map handed on: the rounding of P, polished by the greedy if asked (-1 unmatched).
      perm_rounded: ``[n]`` the Hungarian rounding of P (the assignment of largest mass).
      d_iso: Eq. (1) of ``perm``; d_iso_rounded: Eq. (1) of ``perm_rounded``.
      soft_d_iso: `soft_d_iso` of P under the solver's loss.
      value: the regularised objective at P, soft_d_iso + (2 eps / |M|) sum P log P (slack included), whose
        gradient with respect to D_src and D_tgt is taken by the envelope theorem (see `soft_match`).
      trace: ``[n_outer + 1]`` soft D_iso (solver's loss) of the initial coupling and after each outer step.
      d_iso_trace: ``[n_outer + 1]`` hard D_iso of the row-wise argmax of the same couplings (may be many-to-one).
      epsilon: ``[n_outer]`` the schedule used.
      residual: sum |P - P_previous| of the last outer step (0 at a fixed point).
      marginal_error: sum of |row sums - row masses| of the final Sinkhorn step (columns are exact).
    """

    P: jax.Array
    perm: jax.Array
    perm_rounded: jax.Array
    d_iso: jax.Array
    d_iso_rounded: jax.Array
    soft_d_iso: jax.Array
    value: jax.Array
    trace: jax.Array
    d_iso_trace: jax.Array
    epsilon: jax.Array
    residual: jax.Array
    marginal_error: jax.Array


class _Problem(NamedTuple):
    """The slack-augmented transport problem: real block [n, m], slack column m, slack row n."""

    valid: jax.Array  # [n + 1, m + 1] entries that may carry mass
    log_a: jax.Array  # [n + 1] log row masses (0 where the row carries none)
    log_b: jax.Array  # [m + 1]
    row_ok: jax.Array  # [n + 1] rows with mass
    col_ok: jax.Array  # [m + 1]
    mass: jax.Array  # |M| = min(real n, real m), the mass of the real block


def _problem(ms, mt, dtype) -> _Problem:
    # The paper's virtual vertices, softly: the larger side's surplus mass goes to one slack row or column at zero
    # cost, so exactly min(n, m) units stay on real pairs. With n = m both slacks are empty (doubly stochastic).
    n_s, n_t = jnp.sum(ms).astype(dtype), jnp.sum(mt).astype(dtype)
    k = jnp.minimum(n_s, n_t)
    a = jnp.concatenate([ms.astype(dtype), (n_t - k)[None]])
    b = jnp.concatenate([mt.astype(dtype), (n_s - k)[None]])
    row_ok, col_ok = a > 0, b > 0
    valid = row_ok[:, None] & col_ok[None, :]
    valid = valid.at[-1, -1].set(False)
    safe = jnp.finfo(dtype).tiny
    return _Problem(valid, jnp.log(jnp.maximum(a, safe)), jnp.log(jnp.maximum(b, safe)), row_ok, col_ok, k)


def _lse(x, valid, axis):
    x = jnp.where(valid, x, -jnp.inf)
    top = jnp.max(x, axis=axis, keepdims=True)
    top = jnp.where(jnp.isfinite(top), top, 0.0)
    return jnp.squeeze(top, axis) + jnp.log(jnp.sum(jnp.exp(x - top), axis=axis))


def _augment(C):
    return jnp.pad(C, ((0, 1), (0, 1)))  # slack costs 0


def _sinkhorn(C, pb: _Problem, eps, f, g, n_iter):
    """Log-domain Sinkhorn on the augmented cost ``C`` ``[n + 1, m + 1]`` from potentials (f, g); float32-safe."""
    def step(_, fg):
        f, g = fg
        f = jnp.where(pb.row_ok, eps * (pb.log_a - _lse((g[None, :] - C) / eps, pb.valid, 1)), 0.0)
        g = jnp.where(pb.col_ok, eps * (pb.log_b - _lse((f[:, None] - C) / eps, pb.valid, 0)), 0.0)
        return f, g

    return jax.lax.fori_loop(0, n_iter, step, (f, g))


def _plan(C, pb: _Problem, eps, f, g):
    return jnp.where(pb.valid, jnp.exp((f[:, None] + g[None, :] - C) / eps), 0.0)


def _symmetric(D):
    return jnp.where(jnp.eye(D.shape[0], dtype=bool), 0.0, 0.5 * (D + D.T))


def _argmax_map(P, ms):
    return jnp.where(ms & (jnp.sum(P, axis=1) > 0), jnp.argmax(P, axis=1), -1).astype(jnp.int32)


def _initial_coupling(init, init_kind, pb: _Problem, ms, mt, n, m, dtype, init_eps, n_inner):
    real = ms[:, None] & mt[None, :]
    if init_kind == "uniform":
        # The product coupling: every real pair the same mass, 1 / max(n, m), which meets the slack constraints.
        return jnp.where(real, 1.0 / jnp.maximum(jnp.sum(ms), jnp.sum(mt)).astype(dtype), 0.0)
    init = jnp.asarray(init)
    if init_kind == "map":
        perm = jnp.where(ms, init, -1)
        P = (perm[:, None] == jnp.arange(m)[None, :]) & real
        return P.astype(dtype)
    if init_kind == "coupling":
        return jnp.where(real, init.astype(dtype), 0.0)
    if init_kind == "cost":
        # A cost on its own scale (e.g. the spectral L2 cost): divided by its mean on real pairs, then one Sinkhorn
        # projection at temperature init_eps gives a coupling that prefers the cheap pairs.
        C = init.astype(dtype)
        C = C / jnp.maximum(jnp.sum(jnp.where(real, C, 0.0)) / jnp.maximum(jnp.sum(real), 1), jnp.finfo(dtype).tiny)
        Ca = _augment(jnp.where(real, C, 0.0))
        f, g = _sinkhorn(Ca, pb, init_eps, jnp.zeros(n + 1, dtype), jnp.zeros(m + 1, dtype), n_inner)
        return _plan(Ca, pb, init_eps, f, g)[:n, :m]
    raise AssertionError(init_kind)  # resolved and checked by soft_match


_SOLVER_STATIC = ("loss", "n_thresholds", "init_kind", "n_outer", "n_inner", "polish", "max_sweeps")
_INIT_KINDS = ("auto", "uniform", "map", "cost", "coupling")


def _init_kind(init, init_kind):
    if init_kind not in _INIT_KINDS:
        raise ConfigError(f"init_kind={init_kind!r} is not one of {', '.join(map(repr, _INIT_KINDS))}")
    if init_kind == "auto":
        if init is None:
            return "uniform"
        return "map" if jnp.issubdtype(jnp.result_type(init), jnp.integer) else "cost"
    if init_kind != "uniform" and init is None:
        raise ConfigError(f"init_kind={init_kind!r} needs an init array: a map [n] for 'map', an [n, m] array for "
                          f"'cost' or 'coupling'")
    return init_kind


def _check_init(init, kind, n, m):
    if kind == "uniform":
        return
    want = (n,) if kind == "map" else (n, m)
    if tuple(jnp.shape(init)) != want:
        what = "one target base (or -1) per source base" if kind == "map" else "one row per source base, one " \
            "column per target base"
        raise ConfigError(f"init: shape {tuple(jnp.shape(init))} does not fit init_kind={kind!r}, which needs "
                          f"{list(want)}: {what}")
    if kind != "map" and _known(init) and not np.all(np.isfinite(np.asarray(init))):
        raise ConfigError(f"init: the {kind} has NaN or infinite entries; pass a finite one")


def soft_match(
    D_src: jax.Array,
    D_tgt: jax.Array,
    mask_src: jax.Array | None = None,
    mask_tgt: jax.Array | None = None,
    init: jax.Array | None = None,
    *,
    loss: Loss = "l1",
    init_kind: Literal["auto", "uniform", "map", "cost", "coupling"] = "auto",
    eps_start: float | jax.Array = 0.03,
    eps_end: float | jax.Array = 0.001,
    init_eps: float | jax.Array = 0.1,
    width: float | jax.Array = 0.02,
    n_thresholds: int = 64,
    n_outer: int = 40,
    n_inner: int = 20,
    polish: bool = False,
    neighbor_cutoff: float | jax.Array = 0.2,
    max_sweeps: int = 20,
) -> SoftMatchResult:
    """Minimise `soft_d_iso` over soft correspondences by annealed entropic mirror descent (softassign).

    Each outer step linearises the objective at the current coupling P: its gradient is proportional to
    C = G(P) / |M|, the soft v_iso(s_i | t_j) of Eq. (2) (`tensor_product`). The next coupling is the entropic
    optimal transport plan of C at temperature eps_t, by log-domain Sinkhorn on the slack-augmented marginals, warm
    started from the previous potentials. eps_t falls geometrically from ``eps_start`` to ``eps_end``: early steps
    average over many candidate maps, late ones sharpen P towards a permutation. A fixed point of the step,
    P = Sinkhorn(C(P), eps), is a stationary point of soft_d_iso - (2 eps / |M|) H(P) (entropy H), the Gromov-
    Wasserstein iteration of Peyre et al. (2016) with the paper's L1 loss. The final P is rounded by the Hungarian
    (largest mass) and optionally polished by the paper's greedy (Sec. 5.2).

    Gradients: ``value`` is the regularised objective at the final coupling, computed with P held constant
    (``stop_gradient``), so ``jax.grad`` of it with respect to D_src and D_tgt is the envelope-theorem gradient:
    exact for the value function when the last step reached its fixed point (``residual`` near 0, a constant
    schedule helps), and never a differentiation through the iterations. The distance matrices are symmetrised,
    and their diagonals set to 0, first, so every perturbation keeps the fixed-point condition. ``soft_d_iso`` and
    ``d_iso`` are differentiable the same way (coupling, or map, held fixed).

    Args:
      D_src: ``[n, n]`` normalised geodesic distances between source bases.
      D_tgt: ``[m, m]`` the same for the target.
      mask_src, mask_tgt: ``[n]``, ``[m]`` bool, False for padding.
      init: the start: None (uniform product coupling), an int ``[n]`` map (-1 unmatched: its v_iso table is the
        first cost), a float ``[n, m]`` cost such as `spectral_cost` (turned into a coupling by one Sinkhorn at
        ``init_eps`` after dividing it by its mean), or a ``[n, m]`` coupling with ``init_kind="coupling"``.
      loss: see `soft_d_iso`; width, n_thresholds: its options.
      init_kind: how to read ``init``; ``"auto"`` goes by its dtype (integer: map, float: cost).
      eps_start, eps_end: the temperature schedule (normalised distance units, like v_iso; geometric in between).
      init_eps: temperature of the cost start, relative to the cost's mean.
      n_outer: outer (linearisation) steps; n_inner: Sinkhorn iterations per step. Both fixed, so ``jax.vmap`` over
        pairs never waits on a slow pair.
      polish: run `greedy` (the paper's sequential traversal) from the rounded map.
      neighbor_cutoff: the greedy's base-neighbor radius (`MatchConfig.neighbor_cutoff`: 2r); max_sweeps: its
        sweep cap.

    Returns:
      `SoftMatchResult`.

    Raises:
      ConfigError: as `soft_d_iso`, and an init that does not fit ``init_kind``.

    The kernel recompiles when n, m, the dtype, whether init/masks are given, or a static option (loss,
    n_thresholds, init_kind, n_outer, n_inner, polish, max_sweeps) changes; the temperatures, width and cutoff are
    traced.
    """
    check_inputs(D_src, D_tgt, mask_src, mask_tgt, loss=loss)
    kind = _init_kind(init, init_kind)
    _check_init(init, kind, jnp.shape(D_src)[0], jnp.shape(D_tgt)[0])
    return _soft_match(D_src, D_tgt, mask_src, mask_tgt, init, loss=loss, init_kind=kind, eps_start=eps_start,
                       eps_end=eps_end, init_eps=init_eps, width=width, n_thresholds=n_thresholds, n_outer=n_outer,
                       n_inner=n_inner, polish=polish, neighbor_cutoff=neighbor_cutoff,
                       max_sweeps=max_sweeps)


@functools.partial(jax.jit, static_argnames=_SOLVER_STATIC)
def _soft_match(D_src, D_tgt, mask_src, mask_tgt, init, *, loss, init_kind, eps_start, eps_end, init_eps, width,
                n_thresholds, n_outer, n_inner, polish, neighbor_cutoff, max_sweeps) -> SoftMatchResult:
    n, m = D_src.shape[0], D_tgt.shape[0]
    dtype = D_src.dtype
    ms, mt = _masks(n, m, mask_src, mask_tgt)
    D_src, D_tgt = _symmetric(D_src), _symmetric(D_tgt)
    Ds, Dt = jax.lax.stop_gradient(D_src), jax.lax.stop_gradient(D_tgt)
    pb = _problem(ms, mt, dtype)
    opts = dict(loss=loss, width=width, n_thresholds=n_thresholds)

    def cost(P):
        G = _tensor_product(P, Ds, Dt, ms, mt, **opts)
        s = jnp.maximum(jnp.sum(P), jnp.finfo(dtype).tiny)
        return G / s, jnp.sum(G * P) / (s * s)

    steps = jnp.arange(n_outer, dtype=dtype) / max(n_outer - 1, 1)
    eps_start, eps_end = jnp.asarray(eps_start, dtype), jnp.asarray(eps_end, dtype)
    schedule = eps_start * (eps_end / eps_start) ** steps
    P0 = _initial_coupling(init, init_kind, pb, ms, mt, n, m, dtype, jnp.asarray(init_eps, dtype), n_inner)

    def outer(carry, eps):
        P_aug, f, g = carry
        P = P_aug[:n, :m]
        C, e = cost(P)
        Ca = _augment(jnp.where(ms[:, None] & mt[None, :], C, 0.0))
        f, g = _sinkhorn(Ca, pb, eps, f, g, n_inner)
        P_new = _plan(Ca, pb, eps, f, g)
        hard = _d_iso(Ds, Dt, _argmax_map(P, ms), ms)
        return (P_new, f, g), (e, hard, jnp.sum(jnp.abs(P_new[:n, :m] - P)))

    zeros = (jnp.zeros(n + 1, dtype), jnp.zeros(m + 1, dtype))
    (P_aug, f, g), (trace, hard_trace, residuals) = jax.lax.scan(outer, (_augment(P0), *zeros), schedule)
    P_aug = jax.lax.stop_gradient(P_aug)
    P = P_aug[:n, :m]
    perm_r = hungarian(-P, ms, mt)
    perm = perm_r
    if polish:
        perm = greedy(Ds, Dt, perm_r, ms, mt, neighbor_cutoff=neighbor_cutoff, max_sweeps=max_sweeps).perm

    # The differentiable outputs: the coupling and the maps are constants from here on (envelope theorem), the
    # distance matrices are not.
    soft = _soft_d_iso(P, D_src, D_tgt, ms, mt, **opts)
    neg_entropy = jnp.sum(jnp.where(P_aug > 0, P_aug * jnp.log(jnp.where(P_aug > 0, P_aug, 1.0)), 0.0))
    row_err = jnp.sum(jnp.where(pb.row_ok, jnp.abs(jnp.sum(P_aug, axis=1) - jnp.exp(pb.log_a)), 0.0))
    return SoftMatchResult(
        P=P,
        perm=perm,
        perm_rounded=perm_r,
        d_iso=_d_iso(D_src, D_tgt, perm, ms),
        d_iso_rounded=_d_iso(D_src, D_tgt, perm_r, ms),
        soft_d_iso=soft,
        value=soft + 2.0 * schedule[-1] / pb.mass * neg_entropy,
        trace=jnp.concatenate([trace, jax.lax.stop_gradient(soft)[None]]),
        d_iso_trace=jnp.concatenate([hard_trace, _d_iso(Ds, Dt, _argmax_map(P, ms), ms)[None]]),
        epsilon=schedule,
        residual=residuals[-1],
        marginal_error=row_err,
    )


# ---------------------------------------------------------------------------------------------------------------------
# The two uses in the pipeline


def soft_init(D_src, D_tgt, mask_src=None, mask_tgt=None, *, k: int = 6, sigma=1.0, **options) -> jax.Array:
    """The soft solver as the initial matching (in place of Sec. 5.1's Hungarian): `soft_match` from the paper's
    spectral cost.

    Args:
      D_src, D_tgt, mask_src, mask_tgt: as `soft_match`.
      k, sigma: the embedding's dimension and width (`spectral_cost`).
      **options: passed to `soft_match` (``loss``, ``polish``, the schedule, ...).

    Returns:
      ``[n]`` int32 map, -1 for unmatched sources and padding. Pure and jit/vmap-able, like `soft_match`.
    """
    check_inputs(D_src, D_tgt, mask_src, mask_tgt, loss=options.get("loss"))
    C = spectral_cost(D_src, D_tgt, mask_src, mask_tgt, k=k, sigma=sigma)
    return soft_match(D_src, D_tgt, mask_src, mask_tgt, C, init_kind="cost", **options).perm


def soft_refine(D_src, D_tgt, perm, mask_src=None, mask_tgt=None, **options) -> jax.Array:
    """The soft solver as a refiner of any map: `soft_match` started from ``perm``.

    Args:
      D_src, D_tgt, mask_src, mask_tgt: as `soft_match`.
      perm: the map to refine, an int ``[n]`` array (-1 unmatched; its v_iso table is the first cost), or a soft
        one, a float ``[n, m]`` coupling.
      **options: passed to `soft_match` (e.g. ``polish=True`` to end with the paper's greedy).

    Returns:
      ``[n]`` int32 map, -1 for unmatched sources and padding. Pure and jit/vmap-able, like `soft_match`.
    """
    kind = "map" if jnp.issubdtype(jnp.result_type(perm), jnp.integer) else "coupling"
    return soft_match(D_src, D_tgt, mask_src, mask_tgt, perm, init_kind=kind, **options).perm
