"""The output folder's lock: ``fcntl.flock`` on ``out/.jaxsync.lock`` holding pid, host, start
time and sweep_id. The kernel releases it on kill -9; it is not reliable on NFS."""
from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
from typing import Optional

from ._base import EXIT_IO, EXIT_LOCKED, StoreError, _dumps, _reason, _utc_now


class _LockMixin:
    """Lock handling of SweepStore (needs ``lock_path``, ``out_dir``, ``sweep_id``)."""

    _lock_fd: Optional[int] = None

    def _acquire_lock(self) -> None:
        try:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0),
                         0o644)
        except OSError as exc:
            raise StoreError(f"cannot create lock file {self.lock_path}: {_reason(exc)}",
                             EXIT_IO) from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            try:
                raw = os.pread(fd, 4096, 0)
            except OSError:
                raw = b""
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise StoreError(f"cannot lock {self.lock_path}: {_reason(exc)}",
                                 EXIT_IO) from exc
            try:
                holder = json.loads(raw.decode())
            except ValueError:
                holder = {}
            raise StoreError(
                f"output folder {self.out_dir} is locked by pid {holder.get('pid', '?')} on "
                f"host {holder.get('host', '?')} since {holder.get('start', '?')} (another "
                f"jaxsync run is using it); wait for it to finish or choose another folder",
                EXIT_LOCKED) from None
        try:
            info = _dumps({"pid": os.getpid(), "host": socket.gethostname(),
                           "start": _utc_now(), "sweep_id": self.sweep_id}) + "\n"
            os.ftruncate(fd, 0)
            os.pwrite(fd, info.encode(), 0)
            os.fsync(fd)
        except OSError as exc:
            os.close(fd)
            raise StoreError(f"cannot write lock file {self.lock_path}: {_reason(exc)}",
                             EXIT_IO) from exc
        self._lock_fd = fd

    def _release_lock(self) -> None:
        fd, self._lock_fd = self._lock_fd, None
        if fd is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_UN)
            except OSError:
                pass
            os.close(fd)
