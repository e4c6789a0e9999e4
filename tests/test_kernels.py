"""isojax._kernels: jitted kernels whose traced programs are kept on disk once a folder is named (the CLI's cold
start), the same results as the plain jitted call, vmappable, and a plain call whenever anything fails."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from isojax import _kernels
from isojax._kernels import Kernel
from isojax.stages.cost import IsometryMeasures, isometry_measures


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setitem(_kernels._STATE, "folder", None)  # whatever an in-process CLI test enabled is restored after
    _kernels.enable_kernel_cache(tmp_path)
    return tmp_path


def _scaled(x, y, *, k: int = 2):
    return x[:k] * y


def _pair(rng, n=12):
    P = rng.random((n, 3))
    D = np.linalg.norm(P[:, None] - P[None], axis=-1)
    return jnp.asarray(D), jnp.asarray(D * (1 + 0.01 * rng.standard_normal(D.shape))), jnp.asarray(rng.permutation(n))


def test_with_no_folder_nothing_is_exported(monkeypatch):
    monkeypatch.setitem(_kernels._STATE, "folder", None)  # the library's default (the CLI names a folder)
    assert _kernels.folder() is None
    f = Kernel(_scaled, ("k",))
    np.testing.assert_array_equal(f(jnp.arange(4.0), 2.0, k=3), [0.0, 2.0, 4.0])
    assert not f._calls


def test_a_kernel_writes_its_program_and_a_new_process_reads_it(folder, monkeypatch):
    rng = np.random.default_rng(0)
    D_s, D_t, perm = _pair(rng)
    plain = isometry_measures._jitted(D_s, D_t, perm)
    first = Kernel(isometry_measures.__wrapped__, ())(D_s, D_t, perm)
    assert isinstance(first, IsometryMeasures)  # the NamedTuple comes back as itself
    files = list(folder.glob("isometry_measures-*.jax"))
    assert len(files) == 1
    # A new process: an empty memo, and nothing may be traced again (export fails if called).
    monkeypatch.setattr(jax.export, "export", lambda *a, **k: pytest.fail("traced again"))
    again = Kernel(isometry_measures.__wrapped__, ())(D_s, D_t, perm)
    for a, b, c in zip(plain, first, again, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


def test_each_shape_and_static_argument_has_its_own_program(folder):
    f = Kernel(_scaled, ("k",))
    np.testing.assert_array_equal(f(jnp.arange(4.0), 2.0, k=2), [0.0, 2.0])
    np.testing.assert_array_equal(f(jnp.arange(4.0), 2.0, k=3), [0.0, 2.0, 4.0])
    np.testing.assert_array_equal(f(jnp.arange(5.0), 3.0, k=3), [0.0, 3.0, 6.0])
    np.testing.assert_array_equal(f(x=jnp.arange(5.0), y=3.0, k=3), [0.0, 3.0, 6.0])  # as keywords: the same key
    assert len(list(folder.glob("_scaled-*.jax"))) == 3


def test_under_vmap_a_kernel_is_the_plain_jitted_function(folder):
    rng = np.random.default_rng(1)
    pairs = [_pair(rng) for _ in range(3)]
    D_s, D_t, perm = (jnp.stack(x) for x in zip(*pairs, strict=True))
    batched = jax.vmap(isometry_measures)(D_s, D_t, perm)
    for i, (a, b, p) in enumerate(pairs):
        np.testing.assert_allclose(batched.d_iso[i], isometry_measures._jitted(a, b, p).d_iso, rtol=1e-6)
    assert not list(folder.glob("*.jax"))  # traced inside vmap: nothing exported


def test_a_damaged_file_is_exported_again_and_an_unwritable_folder_is_skipped(folder, tmp_path_factory):
    f = Kernel(_scaled, ("k",))
    f(jnp.arange(4.0), 2.0, k=2)
    (path,) = folder.glob("_scaled-*.jax")
    path.write_bytes(b"not a program")
    np.testing.assert_array_equal(Kernel(_scaled, ("k",))(jnp.arange(4.0), 2.0, k=2), [0.0, 2.0])
    assert path.read_bytes() != b"not a program"
    blocked = tmp_path_factory.mktemp("blocked") / "file"
    blocked.write_text("a file where the folder would be")
    _kernels.enable_kernel_cache(blocked / "kernels")
    np.testing.assert_array_equal(Kernel(_scaled, ("k",))(jnp.arange(4.0), 2.0, k=2), [0.0, 2.0])


def test_a_program_export_cannot_take_falls_back_to_the_plain_call(folder, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("no export here")

    monkeypatch.setattr(jax.export, "export", boom)
    f = Kernel(_scaled, ("k",))
    np.testing.assert_array_equal(f(jnp.arange(4.0), 2.0, k=2), [0.0, 2.0])
    assert list(f._calls.values()) == [None]


def test_two_threads_first_calls_read_and_compile_a_signature_once(folder, monkeypatch):
    import threading
    import time

    f = Kernel(_scaled, ("k",))
    calls = []
    real = Kernel._exported

    def slow(self, *args):
        calls.append(threading.current_thread().name)
        time.sleep(0.2)  # the other thread arrives while this one reads and compiles
        return real(self, *args)

    monkeypatch.setattr(Kernel, "_exported", slow)
    out = {}
    threads = [threading.Thread(target=lambda i=i: out.setdefault(i, f(jnp.arange(4.0), float(i), k=3)))
               for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1
    np.testing.assert_array_equal(out[0], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(out[1], [0.0, 1.0, 2.0])
