"""Writing result files safely: one atomic writer and one JSON encoder, shared by the CLI, the results and the reports.

A file is written to a temporary name in its own folder and moved into place with `os.replace`, so a reader never
sees half a file and a failed write leaves an existing file as it was.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_write", "json_safe", "json_text"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path, data: str | bytes | None = None, *, writer=None) -> None:
    """Write ``data`` (or whatever ``writer(tmp_path)`` writes) to ``path`` atomically.

    Args:
      path: destination file.
      data: text or bytes to write; or None with ``writer``.
      writer: a function that writes the file given its temporary path (e.g. ``fig.savefig``).

    The file gets the usual permissions (0666 minus the umask; `tempfile.mkstemp` makes 0600 files). On any error the
    temporary file is removed and the exception propagates.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".isojax-", suffix=".tmp")
    try:
        if writer is None:
            with os.fdopen(fd, "wb" if isinstance(data, bytes) else "w") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        else:
            os.close(fd)
            writer(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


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
