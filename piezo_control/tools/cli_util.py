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
import multiprocessing
import os
import signal
import sys
import threading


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


class Interrupt:
    """Ctrl-C for a command that forks workers: SIGINT raises KeyboardInterrupt as Python's own handler does,
    and the command prints its one line (``say``) and exits 130.  If it has not exited ``grace_s`` later --
    a pool's teardown can block for good on the queue lock of a worker killed in the middle of a read, and
    with two test suites on two cores piezo-diagnose was still there 30 s after Ctrl-C -- the line is
    printed (once), every child process is killed and the process ends with 130.  A SIGINT that was ignored
    when the command started (a background job) stays ignored."""

    def __init__(self, line: str, grace_s: float = 5.0):
        self.line, self.grace_s = line, float(grace_s)
        self._said = threading.Lock()
        self._done = False
        self._timer = None
        self._previous = None

    def __enter__(self):
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        # after a Ctrl-C the watchdog keeps running: the teardown that can block (a pool's finaliser) may
        # come after this, at the interpreter's exit; a process that ends first takes the daemon thread along
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        return False

    def run(self, fn, *args) -> int:
        """``fn(*args)`` under this handler; Ctrl-C: the line, exit code 130."""
        with self:
            try:
                return fn(*args)
            except KeyboardInterrupt:
                self.say()
                return 130

    def say(self):
        """Print the line, once (whoever comes first: the command's handler or the watchdog)."""
        with self._said:
            if not self._done:
                self._done = True
                print(self.line, file=sys.stderr, flush=True)

    def _handler(self, signum, frame):
        if self._timer is None:
            self._timer = threading.Timer(self.grace_s, self._force)
            self._timer.daemon = True
            self._timer.start()
        raise KeyboardInterrupt

    def _force(self):
        for p in multiprocessing.active_children():
            try:
                p.kill()
            except Exception:
                pass
        self.say()
        os._exit(130)

