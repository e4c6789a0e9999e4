"""``isojax``'s entry point: parse, run the command inside the runtime's guards, print one line for bad input.

Exit status: 0 success, 2 bad input (one line ``isojax: error: <message>``), 1 a bug (a traceback), 128 + N stopped
by signal N (one line ``isojax: interrupted by ...``, no temporary file left).
"""

from __future__ import annotations

import os
import signal
import sys
import traceback
import warnings

from .. import _files
from ..errors import IsojaxError
from . import commands
from .parser import UsageError, build_parser
from .runtime import (
    CliError,
    Progress,
    QuietPipe,
    Signals,
    active_signals,
    check_jax_platform,
    is_jax_backend_error,
    one_line,
)

__all__ = ["main", "console"]


def main(argv: list[str] | None = None) -> int:
    """Runs ``isojax`` with ``argv`` (default: ``sys.argv[1:]``) and returns the exit status: 0, 2 (bad input), 1 (a
    bug) or 128 + N (stopped by signal N)."""
    commits = _files.commit_count()
    out, err = sys.stdout, sys.stderr
    with Signals() as signals:  # first: a Ctrl-C during anything below, imports included, is already ours
        try:
            active_signals.append(signals)
            sys.stdout, sys.stderr = QuietPipe(out), QuietPipe(err)
            return _main(argv, signals, commits)
        except KeyboardInterrupt as e:  # one that arrived outside _main's own handling
            return _interrupted(signals, getattr(e, "signum", None), commits)
        finally:
            signals.hold()
            if signals in active_signals:
                active_signals.remove(signals)
            for stream in (sys.stdout, sys.stderr):
                if isinstance(stream, QuietPipe):
                    stream.flush()
            sys.stdout, sys.stderr = out, err


def console() -> None:
    """The ``isojax`` program (``[project.scripts]``, ``python -m isojax``): `main`, then exit with its status.

    A run stopped by a signal leaves at once with ``os._exit`` once stdout and stderr are flushed (its temporaries are
    removed and its one line printed by then): a Ctrl-C that came while JAX was being imported or was compiling left
    its extension modules in a state in which the interpreter's shutdown crashed (SIGSEGV after the line: 10 of 64
    SIGINTs swept over 0-1.6 s into a FAUST 5K match here, all from 0.95 s on), so the status was -11, not 130.
    """
    status = main()
    if status >= 128:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed pipe: nothing more can reach it
                pass
        os._exit(status)
    sys.exit(status)


def _interrupted(signals: Signals, signum: int | None, commits: int) -> int:
    signals.hold()
    _files.remove_temporaries()
    signum = signum or signals.received or signal.SIGINT
    written = "after writing its output" if _files.commit_count() > commits else "before writing anything"
    print(f"isojax: interrupted by {signal.Signals(signum).name} {written}", file=sys.stderr)
    return 128 + int(signum)


def _main(argv, signals: Signals, commits: int) -> int:
    progress = Progress(enabled=False)

    def on_stage(event: str, name: str) -> None:
        if event != "error":
            signals.check()
        progress(event, name)

    try:
        signals.check()  # one that arrived while the handlers were being installed
        from .._timing import stage_listener

        argv = sys.argv[1:] if argv is None else [os.fspath(a) for a in argv]
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as e:  # --help or --version
            return 0 if e.code is None else e.code if isinstance(e.code, int) else 2
        progress.enabled = args.command == "match" and not args.quiet
        protected = _files.protect(commands.inputs(args))
        with warnings.catch_warnings(record=True) as caught, stage_listener(on_stage), protected:
            if args.command in ("match", "demo"):  # its start (NumPy, SciPy) overlaps JAX's import
                from ..geometry import helper

                helper.start()
            with signals.deferred():  # JAX's C++ extensions load here, where a Ctrl-C must wait (Signals.deferred)
                import jax  # noqa: F401

                check_jax_platform()
            status = getattr(commands, args.run)(args)
            signals.check()  # a signal that library code swallowed still counts
    except UsageError as e:
        command = next((a for a in argv if a in ("match", "demo", "evaluate")), None)
        prog = f"isojax {command}" if e.prog == "isojax" and command else e.prog
        print(f"isojax: error: {one_line(e)}; see '{prog} --help'", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Interrupted, or a Ctrl-C before our handler existed
        return _interrupted(signals, getattr(e, "signum", None), commits)
    except BaseException as e:
        if signals.received is not None:  # the signal surfaced as another exception (e.g. a failed import)
            return _interrupted(signals, None, commits)
        if isinstance(e, (IsojaxError, CliError)):
            print(f"isojax: error: {one_line(e)}", file=sys.stderr)
            return 2
        if isinstance(e, OSError):
            where = f"{e.filename}: " if e.filename else ""
            print(f"isojax: error: {one_line(where + (e.strerror or str(e)))}", file=sys.stderr)
            return 2
        if isinstance(e, MemoryError):
            print("isojax: error: out of memory; use fewer bases (a larger --radius or a smaller --n-bases) or smaller "
                  "meshes", file=sys.stderr)
            return 2
        if is_jax_backend_error(e):
            print(f"isojax: error: JAX cannot start its backend ({one_line(e)[:160]}); check JAX_PLATFORMS and the "
                  "installed JAX (unset JAX_PLATFORMS or set it to cpu)", file=sys.stderr)
            return 2
        if not isinstance(e, Exception):  # SystemExit and the like
            raise
        traceback.print_exc()
        print("isojax: internal error (a bug in isojax); please report it with the command line above",
              file=sys.stderr)
        return 1
    finally:
        progress.stop()
    seen = set()
    for w in caught:
        msg = one_line(w.message)
        if msg not in seen:
            seen.add(msg)
            print(f"isojax: warning: {msg}", file=sys.stderr)
    return status
