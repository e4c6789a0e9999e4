"""Tests of geometry.helper: the second process gives the same bits as this one (spectra, Dijkstra rows), never loads
JAX, is not used where it may not be, and a helper that dies leaves the work to this process."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy.sparse import csgraph

from isojax import MeshGeodesics, load_mesh
from isojax.geometry import helper, laplacian
from isojax.geometry.laplacian import solve_spectrum, spectrum_problem


@pytest.fixture
def fresh_helper(monkeypatch):
    """This process's helper, enabled and started anew for the test (stopped after it)."""
    monkeypatch.delenv(helper.ENV, raising=False)
    monkeypatch.setattr(helper, "enabled", lambda: True)
    monkeypatch.setattr(helper, "_FAILED", False)
    helper.shutdown()
    h = helper.get()
    assert h is not None and h.alive
    yield h
    helper.shutdown()


def test_the_helpers_spectrum_is_this_processs_to_the_bit(fresh_helper, blob):
    L, mass, k = spectrum_problem(blob, 24)
    evals, evecs = fresh_helper.spectrum(L, mass, k, blob.name).result(timeout=60)
    here = solve_spectrum(L, mass, k)
    assert np.array_equal(evals, here.evals) and np.array_equal(evecs, here.evecs)


def test_spectra_later_solves_in_the_helper_and_remembers(fresh_helper, monkeypatch):
    a, b = (load_mesh(m) for m in (_blob(1), _blob(2)))
    solved_here = []
    real = laplacian.spectrum

    def spy(mesh, k):  # what spectra_later solves itself is only what the memo misses
        solved_here.append(mesh) if laplacian.known_spectrum(mesh, k) is None else None
        return real(mesh, k)

    monkeypatch.setattr(laplacian, "spectrum", spy)
    got = helper.spectra_later([a, b, a], 16)()
    assert solved_here == []  # both came from the helper
    assert got[0] is got[2]
    for m, s in zip((a, b), got[:2], strict=True):
        here = solve_spectrum(*spectrum_problem(m, 16))
        assert np.array_equal(s.evecs, here.evecs) and np.array_equal(s.mass, here.mass)


def test_a_dead_helper_leaves_the_spectra_to_this_process(fresh_helper):
    m = load_mesh(_blob(3))
    fresh_helper.proc.kill()
    fresh_helper.proc.wait()
    got = helper.spectra_later([m], 12)()[0]  # sent to a dead helper, or refused: solved here either way
    here = solve_spectrum(*spectrum_problem(m, 12))
    assert np.array_equal(got.evecs, here.evecs)
    assert not fresh_helper.alive
    assert helper.get() is None  # not restarted: this process works alone


def test_dijkstra_rows_split_with_the_helper_are_scipys(fresh_helper):
    geo = MeshGeodesics(load_mesh(_blob(5, 5)))
    sources = np.arange(0, geo.n_vertices, 3)[:41]
    assert len(sources) * geo.n_vertices >= 200_000, "the batch must be large enough to be split"
    calls = []
    real = fresh_helper.dijkstra
    fresh_helper.dijkstra = lambda g, s: calls.append(len(s)) or real(g, s)
    rows = geo.rows(sources)
    assert calls == [len(sources) - len(sources) // 2]
    assert np.array_equal(rows, csgraph.dijkstra(geo.graph, directed=True, indices=sources))
    # a second mesh: its own graph crosses the pipe; the first one's rows are still right
    other = MeshGeodesics(load_mesh(_blob(4, 4)))
    s2 = np.arange(0, other.n_vertices, 5)[:100]
    assert np.array_equal(other.rows(s2), csgraph.dijkstra(other.graph, directed=True, indices=s2))
    s3 = sources + 1
    assert np.array_equal(geo.rows(s3), csgraph.dijkstra(geo.graph, directed=True, indices=s3))
    assert len(calls) == 3


def test_the_helper_forgets_the_least_recently_used_graph_as_this_process_does(fresh_helper):
    meshes = [MeshGeodesics(load_mesh(_blob(10 + i, 2))) for i in range(helper.GRAPHS + 2)]
    for round_ in range(2):  # the second round finds some graphs dropped and sends them again
        for geo in meshes:
            s = np.arange(8) + round_
            got = fresh_helper.dijkstra(geo.graph, s).result(timeout=60)
            assert np.array_equal(got, csgraph.dijkstra(geo.graph, directed=True, indices=s))


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="reads /proc/PID/maps (Linux)")
def test_the_helper_never_imports_jax():
    code = textwrap.dedent("""
        import numpy as np
        from isojax.geometry import helper, laplacian
        helper.enabled = lambda: True
        h = helper.get()
        h.dijkstra(__import__("scipy.sparse").sparse.eye(3, format="csr"), np.arange(3)).result(timeout=60)
        maps = open(f"/proc/{h.proc.pid}/maps").read()
        print("jaxlib" in maps, "scipy" in maps)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "True"]


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs os.sched_setaffinity (Linux)")
def test_no_helper_on_one_core_or_when_turned_off():
    code = ("import os; from isojax.geometry import helper; os.sched_setaffinity(0, {min(os.sched_getaffinity(0))}); "
            "print(helper.get() is None)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "True", out.stderr
    env = dict(os.environ, ISOJAX_HELPER="0")
    out = subprocess.run([sys.executable, "-c", "from isojax.geometry import helper; print(helper.get() is None)"],
                         capture_output=True, text=True, timeout=120, env=env)
    assert out.stdout.strip() == "True", out.stderr


def test_the_helper_leaves_with_its_parent():
    code = ("from isojax.geometry import helper; helper.enabled = lambda: True; h = helper.get(); "
            "h.submit('ping').result(timeout=60); print(h.proc.pid, flush=True); import os; os._exit(0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    pid = int(out.stdout.split()[0])
    for _ in range(100):  # it reads end-of-file and exits (os._exit ran no atexit handler)
        if not _alive(pid):
            break
        subprocess.run(["sleep", "0.05"])
    assert not _alive(pid)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _blob(seed: int, subdivisions: int = 3):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    rng = np.random.default_rng(seed)
    V = m.vertices * (1.0 + 0.2 * rng.standard_normal(3))[None, :]
    return trimesh.Trimesh(V, m.faces, process=False)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_forked_child_forgets_the_parents_helper_and_pool():
    code = textwrap.dedent("""
        import os
        from isojax import _threads
        from isojax.geometry import helper
        helper.enabled = lambda: True
        h = helper.get()
        h.submit("ping").result(timeout=60)
        _threads.each(lambda k: k, range(4))  # the parent's pool has started
        pid = os.fork()
        if pid == 0:  # the parent's helper threads are not here: using its objects would wait forever
            c = helper.get()
            ok = c is not None and c is not h and c.submit("ping").result(timeout=60)
            out = _threads.each(lambda k: k + 1, range(4))
            os._exit(0 if ok and out == {0: 1, 1: 2, 2: 3, 3: 4} else 3)
        _, status = os.waitpid(pid, 0)
        print(os.waitstatus_to_exitcode(status), h.submit("ping").result(timeout=60))
    """)
    env = dict(os.environ, ISOJAX_THREADS="2")
    out = subprocess.run([sys.executable, "-W", "ignore", "-c", code], capture_output=True, text=True, timeout=120,
                         env=env)
    assert out.stdout.split() == ["0", "True"], out.stderr


def test_a_helper_that_never_starts_is_given_up(monkeypatch, tmp_path):
    fake = tmp_path / "not-python"  # what sys.executable is in an application that embeds Python
    fake.write_text("#!/bin/sh\nsleep 60\n")
    fake.chmod(0o755)
    monkeypatch.setattr(sys, "executable", str(fake))
    monkeypatch.setattr(helper, "READY_SECONDS", 1.0)
    monkeypatch.setattr(helper, "enabled", lambda: True)
    monkeypatch.setattr(helper, "_FAILED", False)
    helper.shutdown()
    try:
        h = helper.get()
        m = load_mesh(_blob(5))
        got = helper.spectra_later([m], 12)()[0]  # waits 1 s for the helper, then solves here
        assert np.array_equal(got.evecs, solve_spectrum(*spectrum_problem(m, 12)).evecs)
        assert not h.alive and h.proc.poll() is not None  # stopped
        assert helper.get() is None
    finally:
        helper.shutdown()


def test_a_graph_crosses_the_pipe_once(fresh_helper):
    geo = MeshGeodesics(load_mesh(_blob(6, 2)))
    sent = []
    real = fresh_helper.submit
    fresh_helper.submit = lambda task, *args: sent.append(args[1] is not None) or real(task, *args)
    for s in (np.arange(8), np.arange(8) + 8):
        got = fresh_helper.dijkstra(geo.graph, s).result(timeout=60)
        assert np.array_equal(got, csgraph.dijkstra(geo.graph, directed=True, indices=s))
    assert sent == [True, False]
