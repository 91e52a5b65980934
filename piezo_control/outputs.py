"""Output directories that leave nothing behind when a command fails."""
from __future__ import annotations

import contextlib
from pathlib import Path


@contextlib.contextmanager
def output_dir(out: Path):
    """Create ``out`` (and its missing parents) for the block; if the block raises, remove again the
    directories this call made, as far as they are empty (an error must leave no half-written DIR)."""
    out = Path(out)
    created = []  # directories this call makes, outermost first
    p = out
    while not p.exists():
        created.insert(0, p)
        if p.parent == p:
            break
        p = p.parent
    try:
        out.mkdir(parents=True, exist_ok=True)
        yield out
    except BaseException:
        for d in reversed(created):
            try:
                d.rmdir()
            except OSError:
                pass
        raise
