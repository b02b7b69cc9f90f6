"""Atomic file writes: a temporary file in the destination folder, renamed into place only when
complete, so an interrupted or failing write never leaves a half-written file behind; and an
exclusive lock on an output folder, so two runs never write into it at once."""

from __future__ import annotations

import fcntl
import os
import socket
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` if the block succeeds,
    delete it if the block raises. ``suffix`` lets writers that insist on an extension
    (``np.savez`` adds ``.npz``) keep theirs."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path, suffix)
    fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=f"{_temporary_prefix(path)}{os.getpid()}.",
                                     suffix=suffix)
    os.close(fd)
    # mkstemp creates 0600; give the result the permissions a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temporary, 0o666 & ~umask)
    try:
        yield Path(temporary)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def _temporary_prefix(path: Path) -> str:
    """Hidden temporaries carry the target, the host and the writer's pid, so a later writer can
    tell a dead writer's leftover from a live writer's file (on a shared filesystem too)."""
    return f".{path.name}.{socket.gethostname()}."


def remove_stale_temporaries(path: Path, suffix: str = ".tmp") -> None:
    """Delete temporaries of ``path`` left by writers on this host that no longer run (a killed
    process cannot clean up after itself)."""
    prefix = _temporary_prefix(path)
    for leftover in path.parent.glob(f"{glob_escape(prefix)}*{suffix}"):
        pid = leftover.name[len(prefix):].partition(".")[0]
        if pid.isdigit() and not _process_alive(int(pid)):
            leftover.unlink(missing_ok=True)


def glob_escape(text: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in text)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def ensure_writable_dir(folder: str | os.PathLike, what: str = "outputs") -> Path:
    """Create ``folder`` if needed and prove a file can be written there, before a long run;
    an :class:`OSError` naming the folder otherwise."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        raise OSError(f"cannot write {what} to {folder}: {error.strerror or error}") from None
    return folder


def write_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as temporary:
        temporary.write_bytes(data)


LOCK_NAME = ".lock"
"""The lock file an output folder's writer holds (:func:`exclusive_lock`)."""


class FolderLockedError(ValueError):
    """Another run holds the lock of an output folder."""


@contextmanager
def exclusive_lock(path: str | os.PathLike) -> Iterator[Path]:
    """Hold an exclusive, non-blocking ``flock`` on ``path`` (created if missing) for the block.

    A second holder fails at once with :class:`FolderLockedError` naming the first (host and
    pid are written into the file). The kernel drops the lock when its process ends, however it
    ends, so an interrupted run leaves no stale lock behind and a rerun resumes at once."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "unknown"
            raise FolderLockedError(f"{path.parent} is being written by another run ({holder}, lock {path}); "
                                    "wait for it or choose another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"host {socket.gethostname()} pid {os.getpid()}\n".encode(), 0)
        yield path
    finally:
        os.close(fd)  # releases the lock
