"""The exceptions isojax raises for bad input.

Every message names the input (a file name, or ``<array>``), the problem and the fix, in one line, so the CLI can print
``isojax: error: <message>`` and exit with status 2.
"""

from __future__ import annotations

__all__ = [
    "IsojaxError",
    "MeshError",
    "MeshFileError",
    "NonManifoldError",
    "ComponentError",
    "ConfigError",
    "GroundTruthError",
    "OutputError",
    "IsojaxWarning",
]


class IsojaxError(ValueError):
    """Base class of every error isojax raises for bad input or options."""


class MeshError(IsojaxError):
    """A mesh is not a valid single manifold triangle surface."""


class MeshFileError(MeshError):
    """A mesh file is missing, unreadable, corrupt or empty."""


class NonManifoldError(MeshError):
    """A mesh has edges shared by more than two faces (pass ``allow_nonmanifold=True`` to proceed anyway)."""


class ComponentError(MeshError):
    """A mesh has more than one connected component (pass ``largest_component=True`` to keep the largest)."""


class ConfigError(IsojaxError):
    """An option is out of range, or the shapes it yields cannot be matched (e.g. a radius giving one base)."""


class GroundTruthError(IsojaxError):
    """A ground-truth map file is missing, malformed, or points outside its mesh."""


class OutputError(IsojaxError):
    """An output path that must not or cannot be written: an input, a directory, a special file, a missing folder."""


class IsojaxWarning(UserWarning):
    """Something isojax repaired or worked around in an input: ``"{input}: {what was found}; {what isojax did}"``
    (the CLI prints each as one line ``isojax: warning: ...``)."""
