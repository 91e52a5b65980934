"""What every command's argument parser shares: usage errors as one line, exit code 1, and the
argument types that reject a bad number before anything runs.

``ArgumentParser`` prints ``prog: error: message`` on stderr and exits 1 (argparse's own prints the
usage as well and exits 2): a bad argument reads like every other error of the package.  Sub-parsers
made by ``add_subparsers`` are of the same class.  The types raise ``argparse.ArgumentTypeError``,
which the parser reports as ``prog: error: argument --x: why``.
"""
from __future__ import annotations

import argparse
import math
import sys


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(1, f"{self.prog}: error: {' '.join(str(message).split())}\n")


def error_line(prog: str, exc: BaseException) -> int:
    """Print ``prog: error: message`` (one line, whitespace folded) on stderr; returns the exit code 1."""
    msg = " ".join(str(exc).split()) or type(exc).__name__
    print(f"{prog}: error: {msg}", file=sys.stderr)
    return 1


def _number(text: str, kind, what: str):
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got '{text}'") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text}")
    return v


def finite(text: str) -> float:
    """A finite number."""
    return _number(text, float, "a finite number")


def positive(text: str) -> float:
    """A finite number > 0."""
    v = _number(text, float, "a positive number")
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return v


def nonnegative(text: str) -> float:
    """A finite number >= 0."""
    v = _number(text, float, "a number >= 0")
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text}")
    return v


def positive_int(text: str) -> int:
    v = _number(text, int, "a whole number >= 1")
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text}")
    return v


def nonnegative_int(text: str) -> int:
    v = _number(text, int, "a whole number >= 0")
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text}")
    return v
