"""SIGINT/SIGTERM handling of a sweep: a flag the engine checks between chunks."""
from __future__ import annotations

import logging
import signal
import threading
from typing import Optional

log = logging.getLogger("jaxsync.sweep.store")


class GracefulInterrupt:
    """Context manager: SIGINT/SIGTERM set ``.requested`` (and ``.signum``, the first signal)
    instead of killing the process; the engine checks the flag between chunks and exits with
    ``.exit_code`` (130 SIGINT, 143 SIGTERM). A second signal stops at once (KeyboardInterrupt
    for SIGINT, SystemExit(128 + signum) otherwise) if ``force_on_second``. The previous
    handlers are restored on exit. Outside the main thread it installs nothing."""

    def __init__(self, signals=(signal.SIGINT, signal.SIGTERM), force_on_second: bool = True):
        self.signals = tuple(signals)
        self.force_on_second = force_on_second
        self.requested = False
        self.signum: Optional[int] = None
        self._previous: dict = {}

    @property
    def exit_code(self) -> int:
        return 128 + self.signum if self.requested else 0

    def _handler(self, signum, frame):
        if self.requested and self.force_on_second:
            self._restore()
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)
        if not self.requested:
            self.requested, self.signum = True, signum
            log.warning("received %s: stopping after the current chunk (send it again to stop "
                        "at once)", signal.Signals(signum).name)

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            log.warning("GracefulInterrupt: not in the main thread; no handlers installed")
            return self
        for s in self.signals:
            self._previous[s] = signal.getsignal(s)
            signal.signal(s, self._handler)
        return self

    def _restore(self):
        prev, self._previous = self._previous, {}
        for s, h in prev.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)

    def __exit__(self, *exc):
        self._restore()
        return False
