"""Outputs that leave nothing behind when a command fails.

``check_output_dir`` / ``check_output_file`` tell before a command starts its work whether a
destination can be made at all (a path under a regular file, a directory where a file is wanted, a
parent that cannot be written), so that a bad ``--out`` is one error line and not a traceback after the
run.  ``output_dir`` makes a directory and removes again what it made if the block fails;
``output_files`` writes several files all or nothing.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path


class OutputError(ValueError):
    """A destination that cannot be written (every command reports ValueError as one error line)."""


def _nearest_existing(p: Path) -> Path:
    while not os.path.lexists(p):
        if p.parent == p:
            break
        p = p.parent
    return p


def _check_base(target: Path, base: Path, verb: str):
    if not base.is_dir():
        raise OutputError(f"cannot {verb} {target}: {base} is not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise OutputError(f"cannot {verb} {target}: {base} is not writable")


def check_output_dir(out) -> Path:
    """Raise OutputError unless ``out`` is a writable directory or can be made as one."""
    out = Path(out)
    base = _nearest_existing(out)
    if base == out and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a directory")
    _check_base(out, base, "write in" if base == out else "create")
    return out


def check_output_file(path) -> Path:
    """Raise OutputError unless a file can be written (or replaced) at ``path``; its directory may be
    missing."""
    p = Path(path)
    if os.path.lexists(p) and not p.is_file():
        raise OutputError(f"{p}: exists and is not a regular file")
    _check_base(p, _nearest_existing(p.parent), "write")
    return p


def check_output_files(*paths) -> list:
    """check_output_file for each, and no file given twice."""
    dests = [check_output_file(p) for p in paths]
    if len({os.path.abspath(p) for p in dests}) != len(dests):
        raise OutputError(f"the same file is given for two outputs ({', '.join(map(str, dests))})")
    return dests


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


@contextlib.contextmanager
def output_files(*paths):
    """Write several files all or nothing: checks every destination first, then yields one temporary
    path per destination (beside it, not yet created; its directory made if missing) for the block to
    write; when the block returns, each is moved onto its destination.  If anything fails, the
    temporaries and the directories made are removed and no destination has changed."""
    dests = check_output_files(*paths)
    tmps = [p.with_name(f".{p.name}.{os.getpid()}.tmp") for p in dests]
    with contextlib.ExitStack() as stack:
        try:
            for p in dests:
                stack.enter_context(output_dir(p.parent))
            yield tmps
            for t in tmps:
                if not t.is_file():
                    raise OutputError(f"{t}: not written")
            for t, p in zip(tmps, dests):
                os.replace(t, p)
        finally:
            for t in tmps:
                with contextlib.suppress(OSError):
                    t.unlink()


@contextlib.contextmanager
def staged_dir(out):
    """Write a set of files into ``out`` all or nothing: yields a temporary directory beside ``out`` for the
    block to fill; when it returns, ``out`` is the temporary directory renamed (``out`` did not exist) or
    receives every file written there (``out`` is a directory); if anything fails, ``out`` is unchanged."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        yield tmp
        if not out.exists():
            os.rename(tmp, out)
            return
        if not out.is_dir():
            raise NotADirectoryError(f"{out} exists and is not a directory")
        for f in sorted(tmp.iterdir()):
            os.replace(f, out / f.name)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)

