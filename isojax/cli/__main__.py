"""``python -m isojax.cli``: the same as ``isojax``."""

from .main import console

console()
