"""Ctrl-C while the command line's modules load: one line and exit 130, as during a run.

The ``hevoc`` script and ``python -m hevoc`` import the package before :func:`hevoc.cli.main`
(which handles SIGINT itself) runs; a signal in that time would print a traceback of the import.
:func:`guard_import` installs a handler for that time only, and only when the process is the
command line (``sys.argv[0]`` is the ``hevoc`` script, or ``-m`` while ``python -m hevoc`` locates
the package): a library user's Ctrl-C during ``import hevoc`` stays a ``KeyboardInterrupt``.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

__all__ = ["guard_import", "release_import"]

_previous = None


def _is_command_line() -> bool:
    argv0 = sys.argv[0] if sys.argv else ""
    return argv0 == "-m" or os.path.basename(argv0).removesuffix(".exe") == "hevoc"


def _interrupted(signum, frame):  # pragma: no cover - exercised in a subprocess
    try:
        sys.stderr.write("hevoc: interrupted\n")
        sys.stderr.flush()
    finally:
        os._exit(130)  # nothing is written yet: no output to flush or remove


def guard_import() -> None:
    """Install the import-time SIGINT handler when this process is the command line."""
    global _previous
    if not _is_command_line() or threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        return  # an ignored or custom SIGINT stays as it is
    _previous = signal.signal(signal.SIGINT, _interrupted)


def release_import() -> None:
    """Restore the handler :func:`guard_import` replaced (the package has loaded)."""
    global _previous
    if _previous is not None:
        signal.signal(signal.SIGINT, _previous)
        _previous = None
