"""The command line, ``isojax match | demo | evaluate``: a thin layer over the public functions a notebook calls.

    parser     the flags (each sets one MatchConfig field; the defaults live in MatchConfig alone)
    commands   match, demo, evaluate: check the inputs first, run, write the JSON atomically
    summary    what a run prints
    runtime    signals, a closed stdout, progress lines, the JAX backend check
    main       the entry point, `main` (status returned) and `console` (``[project.scripts] isojax =
               "isojax.cli:console"``: exits with it)
"""

from .main import console, main
from .parser import build_parser
from .summary import format_summary

__all__ = ["main", "console", "build_parser", "format_summary"]
