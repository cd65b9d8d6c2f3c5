"""Whole-or-nothing file writes: a reader (or a crash) sees the old file or the new one."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

#: Prefix of the temporary files, so a folder's owner can recognize and remove leftovers.
TEMP_PREFIX = ".tmp-"


def write_atomically(target: Path, data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8) next to ``target``, ``fsync`` it, rename it over
    ``target`` and sync the folder. A unique temporary name per call, so concurrent
    writers of one target never mix their files (the last rename wins). Raises OSError."""
    target = Path(target)
    descriptor, temporary = tempfile.mkstemp(prefix=TEMP_PREFIX, suffix=".part", dir=target.parent)
    try:
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(data.encode("utf-8") if isinstance(data, str) else data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, target)
    except BaseException:
        try:
            os.unlink(temporary)
        except OSError:
            pass
        raise
    sync_folder(target.parent)


def sync_folder(folder: Path) -> None:
    """Make a rename durable (POSIX); a no-op where folders cannot be opened (Windows)."""
    try:
        descriptor = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass
    finally:
        os.close(descriptor)
