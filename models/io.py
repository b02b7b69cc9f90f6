"""Atomic file writes: a temporary file in the destination folder, renamed into place only when
complete, so an interrupted or failing write never leaves a half-written file behind."""

from __future__ import annotations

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
