"""Tests of the OTT peer in isojax.eval.peers: OTT-JAX's GW returns a valid injection that recovers a relabelled copy,
drops padding, and says in one line how to install ott-jax when it is missing."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from isojax.errors import ConfigError
from isojax.eval.peers import ott_gromov_wasserstein


def test_recovers_a_relabelled_copy_and_drops_padding(sphere_dist):
    pytest.importorskip("ott")
    D = sphere_dist(14, 3)
    p = np.random.default_rng(4).permutation(14)
    Dt = D[p][:, p]  # target base a is source base p[a]
    res = ott_gromov_wasserstein(D, Dt)
    np.testing.assert_array_equal(res.perm, np.argsort(p))
    assert 0.0 < res.info["assigned_mass"] <= 1.0 + 1e-9 and res.seconds > 0
    Dp = np.zeros((16, 16))
    Dp[:14, :14] = Dt
    Dp[14:, :] = np.nan  # padding carries nothing, not even NaN
    ms = np.arange(16) < 14
    padded = ott_gromov_wasserstein(D, Dp, mask_tgt=ms)
    np.testing.assert_array_equal(padded.perm, res.perm)


def test_missing_ott_is_one_line(monkeypatch, sphere_dist):
    from isojax.eval import peers

    peers._solver.cache_clear()
    for name in ["ott", *(k for k in sys.modules if k.startswith("ott."))]:
        monkeypatch.setitem(sys.modules, name, None)  # `import ott...` now raises ImportError
    with pytest.raises(ConfigError, match=r"needs the optional package ott-jax.*pip install") as err:
        ott_gromov_wasserstein(sphere_dist(5, 0), sphere_dist(5, 1))
    assert "\n" not in str(err.value)
    peers._solver.cache_clear()
