"""Whether a service can write where it was told to, asked before it starts work: a
simulation, a recording or a run should not end in a traceback over its output path."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["write_problem"]


def write_problem(path: str | Path, *, directory: bool = False) -> str | None:
    """Why ``path`` cannot be written (``None``: it can). Missing parent directories are
    made, as the writer would; a file is tried by writing ``path`` + ``.tmp`` once
    (removed again), a directory by making it.

    Examples
    --------
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> write_problem(d / "new" / "out.json") is None
    True
    >>> write_problem(d, directory=False)
    '... is a directory, not a file'
    """
    p = Path(path)
    try:
        if directory:
            if p.exists() and not p.is_dir():
                return f"{p} is not a directory"
            p.mkdir(parents=True, exist_ok=True)
            if not os.access(p, os.W_OK | os.X_OK):
                return f"{p}: no permission to write in it"
            return None
        if p.is_dir():
            return f"{p} is a directory, not a file"
        p.parent.mkdir(parents=True, exist_ok=True)
        probe = p.with_name(p.name + ".tmp")
        with open(probe, "a"):
            pass
        probe.unlink()
    except OSError as exc:
        return f"cannot write {p}: {exc.strerror or exc}"
    return None
