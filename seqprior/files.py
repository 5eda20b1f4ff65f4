"""Atomic file writes: every output (USD, joints, BVH, checkpoints) appears whole or not at all."""
from __future__ import annotations

import os
import tempfile
import uuid
from pathlib import Path
from typing import Callable


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)`` to a temporary file beside ``path`` (same folder, so the rename is atomic; same
    suffix, which USD and numpy read the format from), then rename it to ``path``. On any failure,
    interrupts included, the temporary file is removed and ``path`` is left as it was."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex[:8]}.tmp{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def check_writable(path: str | Path) -> Path:
    """Before any work: a file can be made in folder ``path``, or, where it does not exist yet, in the
    nearest of its parents that does (where it would be made). Returns that folder; raises OSError."""
    path = Path(path)
    base = next(p for p in (path, *path.resolve().parents) if p.exists())
    tempfile.TemporaryFile(dir=base).close()
    return base
