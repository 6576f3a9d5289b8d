"""Atomic file replacement and advisory locks.

Every file the project writes goes through :func:`atomic_path` (or the helpers built on it): the
content is written to a unique temporary name in the target's own folder, flushed to disk, and
renamed over the target in one step, so a reader sees the old file or the new one, never half of
one, and a failure (an exception, a full disk, a signal) leaves the old file as it was.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """A temporary path beside ``target``; renamed onto ``target`` when the block ends normally.

    The block writes the file at the yielded path (any way it likes: ``open``, ``zipfile``, a
    library's ``savefig``); on an exception the temporary file is removed and ``target`` is left
    as it was. The rename is atomic on POSIX (same folder, same file system).
    """
    target = Path(target)
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes it 0600; the result gets the usual mode
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:  # the bytes are on disk before the name points at them
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(target: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``target`` atomically; returns ``target`` as a Path."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)
    return Path(target)


def atomic_write_text(target: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``target`` atomically; returns ``target`` as a Path."""
    return atomic_write_bytes(target, text.encode(encoding))


class LockBusy(Exception):
    """Another process holds the lock (and the caller chose not to wait)."""


@contextlib.contextmanager
def locked(folder: str | Path, what: str, wait_s: float = 0.0) -> Iterator[None]:
    """Hold an exclusive advisory lock on ``folder`` (a ``.lock`` file in it) for the block.

    Waits up to ``wait_s`` seconds for a holder to finish, then raises :class:`LockBusy` naming
    ``what`` is locked. The lock dies with its process, so a crashed holder never blocks anyone.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "a+") as f:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as e:
                if e.errno not in (errno.EAGAIN, errno.EACCES):
                    raise
                if time.monotonic() >= deadline:
                    raise LockBusy(f"{what} is in use by another process ({folder / '.lock'}); "
                                   f"wait for it to finish or use another folder") from None
                time.sleep(0.05)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
