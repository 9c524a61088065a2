"""Writing files so that nothing a user saved is lost: checks first, then a temporary file in
the target's folder, fsync, and an atomic rename over the target.

An interrupted write (a kill, a full disk, an exception in the writer) leaves the old file as it
was and no partial new one; ``overwrite=False`` refuses an existing target before anything is
written.
"""
from __future__ import annotations

import contextlib
import os

__all__ = ["atomic_output", "check_target"]


def check_target(path, overwrite: bool) -> str:
    """``path`` as a string, after refusing an existing file unless ``overwrite`` and a folder
    that does not exist."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise IsADirectoryError(f"{path} is a folder, not a file name")
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (--overwrite) to replace it")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"cannot write {path}: the folder {folder} does not exist")
    return path


@contextlib.contextmanager
def atomic_output(path, overwrite: bool = False):
    """Context manager yielding a temporary path beside ``path``; on a clean exit the file is
    fsynced and renamed over ``path``, otherwise removed."""
    path = check_target(path, overwrite)
    folder = os.path.dirname(os.path.abspath(path))
    tmp = os.path.join(folder, f".{os.path.basename(path)}.tmp-{os.getpid()}")
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        with contextlib.suppress(OSError):              # make the rename itself durable
            fd = os.open(folder, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
