"""Writing result files safely: one output check, one atomic writer and one JSON encoder, shared by the CLI, the
results and the reports.

`check_output` decides whether a path may be written: its folder exists and takes a new file, and the path is absent or
a regular file that is not an input of the run (see `protect`). `atomic_write` runs that check, writes a temporary file
in the same folder and moves it into place with `os.replace`, so a reader never sees half a file and a failed write
leaves an existing file as it was. A symbolic link is written through, as the shell's ``>`` does: the link is kept and
the file it names is replaced (and checked like any other destination). Temporary files are registered while they
exist; `remove_temporaries` deletes any that are left (the CLI calls it when a signal stops a run).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import stat
import threading
from pathlib import Path

from .errors import OutputError

__all__ = ["atomic_write", "check_output", "protect", "remove_temporaries", "commit_count", "json_safe", "json_text"]

TMP_PREFIX, TMP_SUFFIX = ".isojax-", ".tmp"  # short, so any legal file name still has a legal temporary name
#: What a file inside a protected input folder may be read as: meshes, ground-truth maps, pair lists.
INPUT_SUFFIXES = frozenset({".off", ".obj", ".ply", ".stl", ".glb", ".gltf", ".dae", ".3mf", ".vts", ".txt", ".map",
                            ".mat", ".npz", ".npy"})

_lock = threading.Lock()
_temporaries: set[str] = set()  # temporary files that exist now (or are about to)
_protected: list[tuple[tuple[int, int] | None, str, str, str]] = []  # (dev, ino) or None, real path, label, path
_commits = [0]  # files atomic_write has moved into place in this process


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ---------------------------------------------------------------------------------------------------------------------
# Inputs are never outputs


@contextlib.contextmanager
def protect(inputs: dict):
    """While in the block, `check_output` (and so `atomic_write`) refuses to replace any of ``inputs``.

    Args:
      inputs: ``{label: path}``, e.g. ``{"the source mesh": "a.off"}``. A file is recognised by its device and inode
        (so through another path, a hard link or a symbolic link too); a folder protects every file under it that
        isojax could read as an input (a mesh, a ``.vts``, a ``.txt``: `INPUT_SUFFIXES`), so a report may still be
        written, and rewritten, inside a dataset folder. Paths that do not exist are skipped.
    """
    entries = []
    for label, path in inputs.items():
        try:
            st = os.stat(path)
        except (OSError, ValueError):
            continue
        key = None if stat.S_ISDIR(st.st_mode) else (st.st_dev, st.st_ino)
        entries.append((key, os.path.realpath(path), label, os.fspath(path)))
    with _lock:
        _protected.extend(entries)
    try:
        yield
    finally:
        with _lock:
            for e in entries:
                _protected.remove(e)


def _input_named_by(st: os.stat_result, real: str) -> tuple[str, str] | None:
    """(label, path) of the protected input that ``real`` (an existing file, stat ``st``) is or lies in, else None."""
    with _lock:
        entries = list(_protected)
    for key, root, label, path in entries:
        if key is not None and key == (st.st_dev, st.st_ino):
            return label, path
        if key is None and real.startswith(root.rstrip(os.sep) + os.sep) and \
                os.path.splitext(real)[1].lower() in INPUT_SUFFIXES:
            return f"a file in {label}", path
    return None


# ---------------------------------------------------------------------------------------------------------------------
# Temporary files


def _create_temporary(folder: Path) -> tuple[str, int]:
    """A new empty temporary file in ``folder``, registered: ``(path, fd)``."""
    while True:
        name = os.path.join(folder, f"{TMP_PREFIX}{os.urandom(6).hex()}{TMP_SUFFIX}")
        with _lock:
            _temporaries.add(name)
        try:
            fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o600)
        except FileExistsError:
            with _lock:
                _temporaries.discard(name)
            continue
        except BaseException:
            _discard(name)
            raise
        return name, fd


def _discard(name: str) -> None:
    with contextlib.suppress(OSError):
        os.unlink(name)
    with _lock:
        _temporaries.discard(name)


def remove_temporaries() -> None:
    """Delete every temporary file that an interrupted `atomic_write` left (safe to call at any time)."""
    with _lock:
        names = list(_temporaries)
    for name in names:
        _discard(name)


# ---------------------------------------------------------------------------------------------------------------------
# The output check and the atomic writer

_KINDS = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a named pipe"),
          (stat.S_ISSOCK, "a socket"))


def check_output(path, *, probe: bool = True) -> Path:
    """Check that ``path`` may be written, before any work is done; returns the file a write replaces.

    ``path`` must name a regular file or nothing yet, in an existing folder; a symbolic link is followed (the file it
    names is what gets written, and it is checked instead). Refused, each with a one-line `OutputError`: an empty
    name or one ending in a path separator, a missing folder, a directory, a device, pipe or socket, an input of the
    run (`protect`), a read-only file, a path the system rejects (too long, a loop of links, ...), and (``probe``) a
    folder that does not take a new file.
    """
    raw = os.fspath(path)
    if not raw or raw.endswith(("/", os.sep)):
        shown = raw or "''"
        raise OutputError(f"{shown}: not a file name; pass a file name for the output, e.g. "
                          f"{os.path.join(raw, 'result.json') if raw else 'result.json'}")
    p = Path(raw)
    is_link = os.path.islink(raw)
    target = Path(os.path.realpath(raw)) if is_link else p
    via = f"a symbolic link to {target}, which " if is_link else ""
    try:
        st = os.stat(target)
    except FileNotFoundError:
        st = None
    except OSError as e:
        raise OutputError(f"{raw}: cannot be used as an output file ({e.strerror}); choose another output path") \
            from None
    folder = target.parent
    if st is None and not folder.is_dir():
        raise OutputError(f"{raw}: the output directory {folder} does not exist; create it or choose another output "
                          "path")
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{raw}: {via}is a directory; pass a file name for the output, e.g. "
                              f"{p / 'result.json'}")
        if not stat.S_ISREG(st.st_mode):
            kind = next((k for test, k in _KINDS if test(st.st_mode)), "not a regular file")
            raise OutputError(f"{raw}: {via}is {kind}, not a regular file; isojax writes only regular files: choose "
                              "another output path")
        named = _input_named_by(st, os.path.realpath(target))
        if named is not None:
            label, where = named
            raise OutputError(f"{raw}: {via}is {label} of this run ({where}); isojax never writes onto its inputs: "
                              "choose another output path")
        if not st.st_mode & 0o222:
            raise OutputError(f"{raw}: {via}is read-only; isojax does not replace a write-protected file: choose "
                              "another output path (or make the file writable)")
    if probe:
        try:
            name, fd = _create_temporary(folder)
        except OSError as e:
            raise OutputError(f"{raw}: cannot write in {folder} ({e.strerror}); choose another output path") from None
        os.close(fd)
        _discard(name)
    return target


def atomic_write(path, data: str | bytes | None = None, *, writer=None) -> None:
    """Write ``data`` (or whatever ``writer(tmp_path)`` writes) to ``path`` atomically, after `check_output`.

    Args:
      path: destination file (a symbolic link is written through).
      data: text or bytes to write; or None with ``writer``.
      writer: a function that writes the file given its temporary path (e.g. ``fig.savefig``).

    A new file gets the usual permissions (0666 minus the umask); a replaced file keeps its own. On any error or
    interruption the temporary file is removed and the exception propagates; ``path`` is then as it was.

    Raises:
      OutputError: `check_output` refuses ``path``.
    """
    target = check_output(path, probe=False)
    try:
        mode = stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        mode = 0o666 & ~_umask()
    tmp = None
    try:
        tmp, fd = _create_temporary(target.parent)
        if writer is None:
            with (os.fdopen(fd, "wb") if isinstance(data, bytes) else os.fdopen(fd, "w", encoding="utf-8")) as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        else:
            os.close(fd)
            writer(tmp)
        os.chmod(tmp, mode)
        os.replace(tmp, target)
        with _lock:
            _temporaries.discard(tmp)
            _commits[0] += 1
    except BaseException:
        if tmp is not None:
            _discard(tmp)
        raise


def commit_count() -> int:
    """How many files `atomic_write` has moved into place in this process (the CLI compares it across a run)."""
    return _commits[0]


# ---------------------------------------------------------------------------------------------------------------------
# JSON


def json_safe(x):
    """Strict-JSON-ready copy: non-finite floats become null, NumPy/JAX scalars and arrays Python ones, tuples lists."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):  # NumPy / JAX arrays and scalars
        return json_safe(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def json_text(obj: dict) -> str:
    """One top-level key per line, each value on one line: readable, and diffable run against run."""
    items = [f" {json.dumps(k)}: {json.dumps(v, allow_nan=False)}" for k, v in json_safe(obj).items()]
    return "{\n" + ",\n".join(items) + "\n}\n"
