"""Jitted kernels whose traced programs a new process reads from disk instead of tracing Python again.

A cold process spent about 2 s of a 5K pair's match tracing and lowering its 30-odd kernels (JAX's persistent
compilation cache skips only XLA's compile, which comes after both). `kernel` is ``jax.jit`` with one addition: once
`enable_kernel_cache` has named a folder (the CLI does, beside the compilation cache; the library never does by
itself), a call with concrete arrays looks up the kernel's exported program (``jax.export``) for those shapes, dtypes
and static arguments and calls it; the first call of a signature exports and writes it. Called with tracers (under
``jax.vmap``, ``jax.jit``, ``jax.grad``) a kernel is the plain jitted function, so kernels stay vmappable. The key
holds a digest of isojax's sources, JAX's version and the platform: a changed kernel is traced again. Whatever fails
(no ``flatbuffers``, an unwritable folder, a program export cannot take) falls back to the plain jitted call.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import tempfile
import threading
from pathlib import Path

import jax

__all__ = ["kernel", "returned", "enable_kernel_cache", "folder"]

_STATE: dict = {"folder": None}  # the folder `enable_kernel_cache` named
_NONE = object()  # no call looked up yet


def enable_kernel_cache(path) -> None:
    """Keep the kernels' traced programs in the folder ``path`` (None: stop), so that a new process reads them
    instead of tracing Python again. Pair it with JAX's persistent compilation cache
    (``jax.config.update("jax_compilation_cache_dir", ...)``), which then skips XLA's compile of them too; the CLI
    turns on both (``~/.cache/isojax/kernels`` and ``~/.cache/isojax/jax``)."""
    _STATE["folder"] = None if path is None else Path(path)


def folder() -> Path | None:
    """The folder `enable_kernel_cache` named (None when off): what `isojax.many`'s workers are given."""
    return _STATE["folder"]


@functools.cache
def _digest() -> str:
    """isojax's sources, JAX's and optax's versions (optax's Hungarian is traced into the assignment), the platform
    and the default float: what a traced program depends on. optax's version is read from its installed metadata:
    importing optax for it took 0.07-0.15 s of every cold start, and most calls never use it."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        optax_version = version("optax")
    except PackageNotFoundError:  # not installed as a distribution (e.g. on the path by hand): ask the module
        import optax

        optax_version = optax.__version__
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    h.update(f"{jax.__version__}/{optax_version}/{jax.default_backend()}/{jax.numpy.zeros(()).dtype}".encode())
    return h.hexdigest()


def _leaf_key(x) -> str:
    if isinstance(x, (bool, int, float)):
        return type(x).__name__
    return f"{getattr(x, 'dtype', type(x).__name__)}{tuple(getattr(x, 'shape', ()))}"


class Kernel:
    """A jitted function (``jax.jit(fun, static_argnames=...)``) that, once `enable_kernel_cache` has been called,
    reads and writes its exported programs (module docstring). Every attribute of the jitted function is its own."""

    def __init__(self, fun, static_argnames: tuple[str, ...]):
        self._jitted = jax.jit(fun, static_argnames=static_argnames)
        self._static = frozenset(static_argnames)
        self._signature = inspect.signature(fun)
        self._name = f"{fun.__module__}.{fun.__qualname__}"
        self._calls: dict = {}  # signature key -> compiled call of the exported program (or None: plain)
        self._lock = threading.Lock()  # two threads' first calls of a signature: one reads it, the other waits
        functools.update_wrapper(self, fun)

    def __getattr__(self, name):
        return getattr(self._jitted, name)

    def __call__(self, *args, **kwargs):
        if _STATE["folder"] is None:
            return self._jitted(*args, **kwargs)
        try:
            bound = self._signature.bind(*args, **kwargs).arguments
        except TypeError:
            return self._jitted(*args, **kwargs)
        static = {k: bound.pop(k) for k in list(bound) if k in self._static}
        leaves, tree = jax.tree.flatten(bound)
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            return self._jitted(*args, **kwargs)
        key = (str(tree), tuple(map(_leaf_key, leaves)), tuple(sorted((k, repr(v)) for k, v in static.items())),
               bool(jax.config.jax_enable_x64))
        call = self._calls.get(key, _NONE)
        if call is _NONE:
            with self._lock:
                call = self._calls.get(key, _NONE)
                if call is _NONE:
                    call = self._calls[key] = self._exported(key, bound, static)
        return self._jitted(*args, **kwargs) if call is None else call(bound)

    def _exported(self, key, bound: dict, static: dict):
        """The compiled call of this signature's exported program, read from the folder or exported and written
        there; None if export or the folder fails (the plain jitted call then). Compiled here, under the kernel's
        lock: a second thread calling the same signature meanwhile waits for it instead of compiling it again."""
        from jax import export

        digest = hashlib.sha256(repr((self._name, _digest(), key)).encode()).hexdigest()[:32]
        path = _STATE["folder"] / f"{self._name.rsplit('.', 1)[-1]}-{digest}.jax"
        try:
            exp = export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # none yet, or a damaged or foreign file: export (again)
            exp = None
        if exp is None:
            try:
                jitted = self._jitted
                exp = export.export(jax.jit(lambda b: jitted(**b, **static)))(bound)
                data = exp.serialize()
            except Exception:
                return None
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
                with os.fdopen(fd, "wb") as f:
                    f.write(data)
                os.replace(tmp, path)
            except OSError:
                pass
        try:
            return jax.jit(exp.call).lower(bound).compile()
        except Exception:
            return None


def returned(cls):
    """Class decorator for a NamedTuple a kernel returns: registered with ``jax.export`` so that the kernel's exported
    program can be written and read (under the name ``isojax.<module>.<class>``)."""
    from jax import export

    try:
        export.register_namedtuple_serialization(cls, serialized_name=f"{cls.__module__}.{cls.__qualname__}")
    except ValueError:  # registered already (a module imported twice)
        pass
    return cls


def kernel(fun=None, *, static_argnames: tuple[str, ...] = ()):
    """``jax.jit`` (as a decorator, with or without ``static_argnames``) whose traced programs are kept on disk once
    `enable_kernel_cache` names a folder (module docstring)."""
    if fun is None:
        return functools.partial(kernel, static_argnames=tuple(static_argnames))
    return Kernel(fun, tuple(static_argnames))
