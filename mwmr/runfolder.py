"""A run's output folder is one unit (docs/design.md §5.3).

A run holds an exclusive lock on its folder while it runs (a second run into the same
folder is refused at once, naming the holder); before it writes, it removes what an earlier
run left under the names it writes itself, so old results never stand beside new ones.
The lock is an ``flock`` on ``.mwmr.lock`` in the folder: the operating system releases it
when the process ends, however it ends. A process forked while it holds one (a local Dask
worker, :mod:`mwmr.parallel`) closes its copy of the descriptor at once, so that only the
run's own process holds the lock.
"""

from __future__ import annotations

import fcntl
import os
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

LOCK_NAME = ".mwmr.lock"

_held: set[int] = set()
"""Descriptors of the locks this process holds."""


def _close_held_in_child() -> None:
    # closing (not unlocking: that would release the parent's lock) the inherited copies
    for fd in _held:
        os.close(fd)
    _held.clear()


os.register_at_fork(after_in_child=_close_held_in_child)


class OutputError(Exception):
    """The output folder cannot be used (exit status 2); the message names it."""


class FolderBusy(OutputError):
    """Another run holds the output folder."""


def check_folder(path: Path) -> Path:
    """``path`` as an output folder: missing (it will be made) or a writable folder.

    Raises
    ------
    OutputError
        ``path`` is a file, or a folder this process cannot write.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{path}: --out exists and is not a folder")
    if path.is_dir() and not os.access(path, os.W_OK | os.X_OK):
        raise OutputError(f"{path}: --out is a folder this process cannot write")
    return path


@contextmanager
def run_folder(path: Path, outputs: Iterable[str]) -> Iterator[Path]:
    """Hold ``path`` for one run and clear the files an earlier run left there.

    Parameters
    ----------
    path : Path
        The run's folder (created if missing).
    outputs : iterable of str
        Glob patterns of the files the run writes (``log.csv``, ``fig*.png``, ...): matching
        files from an earlier run are removed before the run starts.

    Yields
    ------
    Path
        The folder.

    Raises
    ------
    FolderBusy
        Another process holds the folder.
    OutputError
        The folder cannot be created or written (a file of that name, permissions).
    """
    path = check_folder(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd = os.open(path / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise OutputError(f"{path}: cannot use as output folder: {exc.strerror}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "unknown"
            raise FolderBusy(f"{path}: in use by another run ({holder}); choose another "
                             "--out or wait for it to end") from None
        _held.add(fd)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}: {' '.join(sys.argv)}\n".encode(), 0)
        try:
            for pattern in outputs:
                for stale in path.glob(pattern):
                    stale.unlink()
        except OSError as exc:
            raise OutputError(f"{path}: cannot remove the earlier run's {exc.filename}: "
                              f"{exc.strerror}") from None
        yield path
    finally:
        _held.discard(fd)
        os.close(fd)  # releases the lock
