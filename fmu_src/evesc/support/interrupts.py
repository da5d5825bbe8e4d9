"""SIGINT and SIGTERM held off while FMU code runs, delivered between steps.

Python's default SIGINT handler raises KeyboardInterrupt at whatever bytecode runs when the signal lands,
which during a co-simulation is most often inside a slave, under pythonfmu's C++ wrapper: an exception
there is fmi2Fatal, and pythonfmu 0.7 then frees objects it still uses (fmi_slave.py). While FMUs run,
`deferred()` replaces the handlers by one that only records the signal; the master asks `pending` between
communication steps and unwinds with `Interrupted`, frees its FMUs, and on leaving the block the previous
handlers are restored and the signal is delivered to them (KeyboardInterrupt for SIGINT by default).
Outside the main thread (signal handlers cannot be set there) nothing changes.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    """Unwinds the master after a deferred signal; `deferred()` turns it back into the signal."""


class _Pending:
    def __init__(self):
        self.signum: int | None = None

    def __call__(self, signum, frame):   # the handler: only record
        self.signum = signum

    def check(self) -> None:
        if self.signum is not None:
            raise Interrupted(self.signum)


@contextmanager
def deferred():
    pending = _Pending()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in SIGNALS:
            # An ignored signal stays ignored; one handled outside Python (getsignal None) cannot be restored.
            if signal.getsignal(sig) not in (signal.SIG_IGN, None):
                previous[sig] = signal.signal(sig, pending)
    try:
        yield pending
    except Interrupted:
        pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if pending.signum is not None:
            # The block is left (its FMUs freed): the signal goes to the handler it was meant for, and if
            # that one returns, the run still stopped early: no result.
            signal.raise_signal(pending.signum)
            if pending.signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + pending.signum)


interrupted = False   # set by remember_sigint's handler


def remember_sigint() -> None:
    """SIGINT raises KeyboardInterrupt as by default, and sets `interrupted` (main thread only)."""
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupt)


def _interrupt(signum, frame):
    global interrupted
    interrupted = True
    raise KeyboardInterrupt


def ignore_from_now() -> None:
    """SIGINT and SIGTERM ignored: the program has finished its work and only cleans up (main thread only)."""
    if threading.current_thread() is threading.main_thread():
        for sig in SIGNALS:
            signal.signal(sig, signal.SIG_IGN)


def forget_handled_interrupt() -> None:
    """Clear CPython's record of an unhandled KeyboardInterrupt (_Py_UnhandledKeyboardInterrupt, which some
    interrupted import can leave set though the program handled it): when set, `python -m evesc.cli` exits
    by SIGINT instead of with its own exit code. Best effort: the flag is CPython's, not an API."""
    try:
        import ctypes
        ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt").value = 0
    except (ImportError, ValueError, AttributeError):
        pass


def exit_on_sigterm() -> None:
    """SIGTERM as SystemExit(143) (main thread only): finally blocks and atexit then remove temp files."""
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
        signal.signal(signal.SIGTERM, _terminate)


def _terminate(signum, frame):
    raise SystemExit(128 + signum)
