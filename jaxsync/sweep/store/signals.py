"""SIGINT/SIGTERM handling of a sweep: a flag the engine checks between chunks.

One process-wide state: :func:`install` (called first thing by the CLI, before jax is imported,
so that a signal at any moment of the start-up is caught) puts a handler on SIGINT and SIGTERM
that only records the first signal; :class:`GracefulInterrupt` (the engine's context manager)
adopts that state, so a signal received during the start-up (imports, build, compile) stops the
sweep before its first chunk. A second signal stops at once: in a CLI process
(:func:`set_hard_stop`) by writing the one-line message with the resume command and exiting
128 + signum; in-process, by raising :class:`InterruptedBySignal` (a KeyboardInterrupt) for
SIGINT, :class:`TerminatedBySignal` (a SystemExit with code 128 + signum) otherwise.

The handler never raises on the first signal: raising there (Python's default SIGINT handler)
can land inside a garbage-collection callback of a C extension, where the exception is printed
as "Exception ignored" and swallowed, and the run goes on.
"""
from __future__ import annotations

import logging
import os
import signal
import threading
from typing import Optional

log = logging.getLogger("jaxsync.sweep.store")

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class InterruptedBySignal(KeyboardInterrupt):
    """A second SIGINT: stop at once."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signum)
        self.signum = signum
        self.exit_code = 128 + signum


class TerminatedBySignal(SystemExit):
    """A second SIGTERM (or another non-SIGINT signal): stop at once, exit 128 + signum."""

    def __init__(self, signum: int):
        super().__init__(128 + signum)
        self.signum = signum
        self.exit_code = 128 + signum


class _State:
    def __init__(self):
        self.signum: Optional[int] = None     # the first signal received
        self.count = 0
        self.force_on_second = True
        self.graceful = True                  # False: the first signal stops at once too
        self.active = False                   # a GracefulInterrupt is checking the flag
        self.hard_stop = None                 # line(signum) -> str: stop at once = os._exit
        self.previous: dict = {}              # handlers before install()
        self.installed = False


_STATE = _State()


def _handler(signum, frame):
    st = _STATE
    st.count += 1
    first = st.signum is None
    if first:
        st.signum = signum
        if st.graceful:
            if st.active:
                log.warning("received %s: stopping after the current chunk (send it again to "
                            "stop at once)", signal.Signals(signum).name)
            return
    if st.force_on_second or (first and not st.graceful):
        if st.hard_stop is not None:
            _exit_now(signum)
        if signum == signal.SIGINT:
            raise InterruptedBySignal(signum)
        raise TerminatedBySignal(signum)


def _exit_now(signum: int) -> None:
    """Stop at once in a process: write the one line and ``os._exit(128 + signum)``. Raising
    instead can land in a garbage-collection or weakref callback, where Python prints the
    exception as "Exception ignored" and the run goes on. Nothing is lost by the hard exit:
    chunk files are written atomically and verified on resume, the lock is released by the
    kernel, a torn manifest line is ignored (the store's kill -9 guarantees), and the temp
    file of a write cut short is deleted first (a chunk or provenance file being written when
    the signal came: the folder is left as a finished chunk leaves it)."""
    try:
        from ...runtime import remove_partial_files
        remove_partial_files()
        line = _STATE.hard_stop(signum)
        os.write(2, (line.rstrip("\n") + "\n").encode("utf-8", "replace"))
    finally:
        os._exit(128 + signum)


def set_hard_stop(line) -> None:
    """In a process (the CLI): a signal that stops at once writes ``line(signum)`` to stderr
    and exits 128 + signum at once; None (default, and in-process use) raises instead."""
    _STATE.hard_stop = line


def install(signals=SIGNALS) -> bool:
    """Catch ``signals`` from now on (state reset). Main thread only (returns False elsewhere)."""
    if threading.current_thread() is not threading.main_thread():
        return False
    if _STATE.installed:
        uninstall()
    _STATE.signum, _STATE.count, _STATE.force_on_second = None, 0, True
    _STATE.graceful, _STATE.active, _STATE.hard_stop = True, False, None
    _STATE.previous = {s: signal.getsignal(s) for s in signals}
    for s in signals:
        signal.signal(s, _handler)
    _STATE.installed = True
    return True


def uninstall() -> None:
    """Restore the handlers that :func:`install` replaced."""
    prev, _STATE.previous = _STATE.previous, {}
    for s, h in prev.items():
        signal.signal(s, h if h is not None else signal.SIG_DFL)
    _STATE.installed = False


def settle() -> None:
    """From now on a signal is only recorded (the command's outcome is decided and reported)."""
    _STATE.graceful, _STATE.force_on_second = True, False


def ignore(signals=SIGNALS) -> None:
    """Ignore ``signals`` until the process exits (its outcome is printed; Python's teardown
    would otherwise put the default handlers back and a late SIGTERM would kill it silently
    with another exit status)."""
    if threading.current_thread() is threading.main_thread():
        for s in signals:
            signal.signal(s, signal.SIG_IGN)


def set_graceful(graceful: bool) -> None:
    """True: the first signal is only recorded (a sweep stops at its next check); False: it
    stops at once, like the second (commands without a chunk boundary to stop at)."""
    _STATE.graceful = bool(graceful)


def installed() -> bool:
    return _STATE.installed


def received() -> Optional[int]:
    """The first signal received since :func:`install` (None if none)."""
    return _STATE.signum


def exit_code() -> int:
    return 128 + _STATE.signum if _STATE.signum is not None else 0


class GracefulInterrupt:
    """Context manager: SIGINT/SIGTERM set ``.requested`` (and ``.signum``, the first signal)
    instead of killing the process; the engine checks the flag between chunks and exits with
    ``.exit_code`` (130 SIGINT, 143 SIGTERM). A signal received before entering (after the CLI's
    :func:`install`) counts. A second signal stops at once (KeyboardInterrupt for SIGINT,
    SystemExit(128 + signum) otherwise) if ``force_on_second``. Handlers it installed itself
    are restored on exit. Outside the main thread it installs nothing."""

    def __init__(self, signals=SIGNALS, force_on_second: bool = True):
        self.signals = tuple(signals)
        self.force_on_second = force_on_second
        self._owner = False
        self._active = False

    @property
    def requested(self) -> bool:
        return self._active and _STATE.signum is not None

    @property
    def signum(self) -> Optional[int]:
        return _STATE.signum if self._active else None

    @property
    def exit_code(self) -> int:
        return 128 + self.signum if self.requested else 0

    @property
    def _handler(self):
        return _handler

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            log.warning("GracefulInterrupt: not in the main thread; no handlers installed")
            return self
        if not _STATE.installed:
            install(self.signals)
            self._owner = True
        self._saved = (_STATE.force_on_second, _STATE.graceful, _STATE.active)
        _STATE.force_on_second, _STATE.graceful, _STATE.active = self.force_on_second, True, True
        self._active = True
        return self

    def settle(self) -> None:
        """The stop is being reported: from now on a signal is only recorded."""
        if self._active:
            settle()

    def _restore(self):
        if self._owner:
            uninstall()
            self._owner = False

    def __exit__(self, *exc):
        if self._active:
            _STATE.force_on_second, _STATE.graceful, _STATE.active = self._saved
            if _STATE.signum is not None:
                # the stop was reported (or is on its way up): later signals are only recorded
                _STATE.force_on_second, _STATE.graceful = False, True
        self._restore()
        return False
