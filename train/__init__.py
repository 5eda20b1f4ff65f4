"""Training entry points: ``seqprior-train`` (cli.py) and ``seqprior-train-lifter`` (lifter_cli.py)."""
from __future__ import annotations

from pathlib import Path

from seqprior.files import check_writable


def check_run_paths(out: Path, bvh: Path | None, init: Path | None) -> None:
    """The paths both training CLIs take, checked before any work. Raises ValueError (one line)."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: --out is a file, not a run folder")
    try:                                  # a run folder that cannot be written fails before any work
        check_writable(out)
    except OSError as e:
        raise ValueError(f"{out}: cannot write the run folder ({e.strerror or e})") from None
    if bvh is not None and not bvh.is_dir():
        raise ValueError(f"{bvh}: --bvh is not a folder")
    if init is not None and not init.is_file():
        raise ValueError(f"{init}: --init is not a file")
