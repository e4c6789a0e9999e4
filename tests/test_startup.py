"""A cold start: `import isojax` and `isojax --help` load no JAX, and the CLI's persistent compilation cache and kept
traced programs go to the per-user folder, or nowhere with ISOJAX_COMPILE_CACHE=0. Each test runs a fresh Python
process."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import trimesh


def python(code: str, env=None, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def test_import_and_help_do_not_load_jax():
    p = python("import sys, isojax\n"
               "assert 'jax' not in sys.modules, 'import isojax loaded jax'\n"
               "from isojax.cli import main\n"
               "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
               "assert 'jax' not in sys.modules, 'isojax --help loaded jax'\n"
               "isojax.MatchConfig.paper(radius=0.2)\n"
               "assert 'jax' not in sys.modules, 'MatchConfig loaded jax'\n"
               "print('ok')")
    assert p.returncode == 0 and p.stdout.strip().endswith("ok"), p.stderr


def test_names_load_on_first_use():
    p = python("import isojax, sys\n"
               "assert set(isojax.__all__) <= set(dir(isojax))\n"
               "f = isojax.match\n"
               "assert 'jax' in sys.modules and callable(f)\n"
               "try:\n    isojax.no_such_name\nexcept AttributeError:\n    print('ok')")
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr


@pytest.fixture(scope="module")
def mesh_files(tmp_path_factory, blob):
    d = tmp_path_factory.mktemp("startup")
    V, F = blob.vertices, blob.faces
    trimesh.Trimesh(V, F, process=False).export(d / "a.off")
    trimesh.Trimesh(V * 1.01, F, process=False).export(d / "b.off")
    return d / "a.off", d / "b.off"


def test_an_off_file_is_read_without_trimesh(mesh_files):
    # trimesh takes 0.4 s to import: an OFF file has isojax's own reader, and so does the default method's path
    p = python("import sys, isojax\n"
               f"m = isojax.load_mesh({str(mesh_files[0])!r})\n"
               "import isojax.pipeline, isojax.tracked.method\n"
               "assert m.n_faces > 0 and 'trimesh' not in sys.modules, 'trimesh was imported'\n"
               "assert 'scipy.optimize' not in sys.modules, 'scipy.optimize was imported'\n"
               "print('ok')")
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr


@pytest.mark.slow
def test_the_cli_fills_its_compile_cache_unless_told_not_to(tmp_path, mesh_files):
    a, b = mesh_files
    code = f"from isojax.cli import main; raise SystemExit(main(['match', {str(a)!r}, {str(b)!r}, '-q']))"
    on, off = tmp_path / "on", tmp_path / "off"
    p = python(code, env={"XDG_CACHE_HOME": str(on)})
    assert p.returncode == 0, p.stderr
    assert any((on / "isojax" / "jax").iterdir()), "no compiled kernel was cached"
    kept = sorted(p.name for p in (on / "isojax" / "kernels").glob("*.jax"))
    assert any(n.startswith("zoomout_local-") for n in kept), kept  # the traced programs too (isojax._kernels)
    # A second process reads them: no new program is written.
    p2 = python(code, env={"XDG_CACHE_HOME": str(on)})
    assert p2.returncode == 0, p2.stderr
    assert sorted(p.name for p in (on / "isojax" / "kernels").glob("*.jax")) == kept
    p = python(code, env={"XDG_CACHE_HOME": str(off), "ISOJAX_COMPILE_CACHE": "0"})
    assert p.returncode == 0, p.stderr
    assert not (off / "isojax").exists()
