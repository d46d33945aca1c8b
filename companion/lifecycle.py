"""Processes that always end (issue 13 item 4): stop signals, parent death, start-up failures.

* :func:`die_with_parent`: ``PR_SET_PDEATHSIG`` (Linux, through ``ctypes`` ``prctl``) so that the
  kernel sends SIGTERM when the launcher dies, even by SIGKILL; then the usual checks.
* :class:`StopSignals`: SIGTERM / SIGINT handling of a process that keeps a record. Before the
  main loop (``running`` false) a stop signal raises :class:`StopRequested` at once: start-up
  waits end, nothing is lost. In the loop it sets the stop event (the loop ends at the next wait
  and saves); if the loop has not noticed within ``grace_s`` (a blocking call: a lockstep grant,
  a socket) SIGUSR1 interrupts it with :class:`StopRequested`, and the ``finally`` of the loop
  saves. A second stop signal interrupts at once. While saving, signals are only noted.
* :func:`run_guarded` / :func:`hard_exit`: a process's ``main``: any exception prints one line
  ``error: <who>: <Type>: <message>`` on stderr, the registered cleanups run (close the zenoh
  session, the MAVLink link and its tlog, save what exists), and the exit status is non-zero;
  ``hard_exit`` ends the interpreter with ``os._exit`` so that no library thread (zenoh) keeps a
  failed process alive.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import threading
from typing import Callable

from companion.usage import EXIT_USAGE, UsageError

log = logging.getLogger(__name__)

#: prctl(2) option: signal sent to this process when its parent dies.
PR_SET_PDEATHSIG: int = 1
#: Exit status of a process that failed (exception at start-up or in the loop).
EXIT_FAILED: int = 1


class StopRequested(BaseException):
    """A stop signal interrupted the process (unwinds to the loop's ``finally``, which saves)."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"stopped by signal {signum}")
        self.signum = int(signum)


class ParentGone(RuntimeError):
    """The process that started us is already gone."""


def set_pdeathsig(sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel for ``sig`` when our parent dies (Linux ``prctl``); False where unavailable."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def die_with_parent(parent_pid: int | None, sig: int = signal.SIGTERM) -> bool:
    """``PR_SET_PDEATHSIG`` when ``parent_pid`` is our direct parent (the launcher); refuse to start
    if ``parent_pid`` is already gone (it died between our fork and now). A ``parent_pid`` that is
    an ancestor further up is left to the ``--parent-pid`` watchdog. Returns whether the prctl
    took effect."""
    if parent_pid is None:
        return False
    ok = set_pdeathsig(sig) if os.getppid() == int(parent_pid) else False
    try:
        os.kill(int(parent_pid), 0)
    except ProcessLookupError:
        raise ParentGone(f"parent process {parent_pid} is gone") from None
    except PermissionError:
        pass
    return ok


class StopSignals:
    """SIGTERM / SIGINT (and SIGUSR1 for the grace timeout) of a recording process; see the module
    docstring. ``on_stop()`` (set the stop event, wake the waits) is called from the handler."""

    def __init__(self, on_stop: Callable[[], None], grace_s: float) -> None:
        self.on_stop = on_stop
        self.grace_s = float(grace_s)
        self.running = False        #: in the main loop (a stop is then noted first, interrupted later)
        self.saving = False         #: saving the record: signals are only noted
        self.signum: int | None = None
        self._timer: threading.Timer | None = None
        for s in (signal.SIGTERM, signal.SIGINT):
            signal.signal(s, self._handle)
        signal.signal(signal.SIGUSR1, self._interrupt)

    def _handle(self, signum, frame) -> None:
        first = self.signum is None
        self.signum = signum if first else self.signum
        self.on_stop()
        if self.saving:
            return
        if not self.running or not first:
            raise StopRequested(signum)
        self._timer = threading.Timer(self.grace_s, self._kick)
        self._timer.daemon = True
        self._timer.start()

    def _kick(self) -> None:
        if self.running and not self.saving:
            try:
                signal.pthread_kill(threading.main_thread().ident, signal.SIGUSR1)
            except (OSError, ValueError):
                pass

    def _interrupt(self, signum, frame) -> None:
        if self.running and not self.saving:
            raise StopRequested(self.signum or signum)

    def exit_status(self, code: int) -> int:
        """``code``, or ``128 + signal`` when a stop signal ended the process."""
        return 128 + int(self.signum) if self.signum is not None and code == 0 else code


#: cleanups of the live processes (``finish`` of each MeshProcess), run by :func:`run_guarded`
_CLEANUPS: list[Callable[[], None]] = []


def register_cleanup(fn: Callable[[], None]) -> None:
    _CLEANUPS.append(fn)


def run_cleanups() -> None:
    while _CLEANUPS:
        fn = _CLEANUPS.pop()
        try:
            fn()
        except BaseException as exc:  # noqa: BLE001  (a cleanup never hides the first error)
            log.error("cleanup failed: %s", exc)


def one_line(exc: BaseException) -> str:
    msg = " ".join(str(exc).split()) or "(no message)"
    return f"{type(exc).__name__}: {msg}"


def run_guarded(who: str, body: Callable[[], int]) -> int:
    """``body()``'s exit status; an exception prints ``error: <who>: <Type>: <message>`` on stderr
    (one line, no traceback) and gives :data:`EXIT_FAILED`; a stop signal gives ``128 + signal``.
    The registered cleanups always run."""
    error = None
    try:
        code = int(body() or 0)
    except StopRequested as exc:
        code = 128 + exc.signum
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else EXIT_FAILED
    except UsageError as exc:  # a bad scenario / argument found while starting: one line, exit 2
        error, code = f"error: {exc}", EXIT_USAGE
    except Exception as exc:  # noqa: BLE001  (every start-up / loop failure ends the process)
        error, code = f"error: {who}: {one_line(exc)}", EXIT_FAILED
    finally:
        run_cleanups()      # each cleanup's own failure is logged, never raised
    if error is not None:   # last, after anything the cleanups logged: the launcher reads the last line
        try:
            print(error, file=sys.stderr, flush=True)
        except (OSError, ValueError):       # stderr on a full disk: the exit status still says it
            pass
    return code


def hard_exit(code: int) -> None:
    """Flush stdout / stderr and end the interpreter now (``os._exit``): library threads that a
    failed start-up left behind cannot keep the process alive."""
    for fh in (sys.stdout, sys.stderr):
        try:
            fh.flush()
        except (OSError, ValueError):
            pass
    logging.shutdown()
    os._exit(int(code) & 0xFF)
