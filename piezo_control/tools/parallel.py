"""Work split over forked processes, for the tools' independent fits (no rclpy here).

``fork_map(fn, n, jobs)`` returns ``[fn(0), ..., fn(n - 1)]`` in that order, computed in up to ``jobs``
processes forked from this one.  The children inherit everything ``fn`` needs (closures, models, arrays)
by the fork, so ``fn`` itself is never pickled; only its results come back (they must pickle).  The
results are the same as the sequential ones: each item runs the same code on the same inherited data.

It runs sequentially when ``jobs <= 1``, when there is a single item, where ``fork`` is not available,
and inside a daemonic process (a worker of another pool: its children would not be allowed).

Each child runs its BLAS with one thread (``threadpoolctl``, when installed): the parent's BLAS
would otherwise start one thread per core in every child, and ``jobs`` children on as many cores
then run slower than one process (measured: a diagnosis 11.6 s of selection alone, 17.5 s with two
children whose BLAS kept its two threads).
"""
from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal

try:
    from threadpoolctl import threadpool_limits
except ImportError:                    # a ROS install without it: the children keep the BLAS default
    threadpool_limits = None

_TASK = None
_FOLLOW = None


def _run(i):
    return _TASK(i)


def _run_follow(arg):
    return _FOLLOW(arg)


def _child_init():
    # Ctrl-C reaches the whole process group: the parent stops the pool (terminate), the children do not
    # print a KeyboardInterrupt traceback each
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _one_blas_thread()


def _one_blas_thread():
    if threadpool_limits is not None:  # optional: without it the children keep the BLAS default
        threadpool_limits(limits=1)


class one_blas_thread_here:
    """A context in which this process's BLAS runs one thread (``threadpoolctl``; a no-op without it).

    For work made of many small matrix products (seed 001's network training: 10-20 hidden units, a
    Jacobian of a few thousand rows): BLAS threads buy nothing there and, on a loaded machine, cost a
    lot (measured with both cores busy: ``piezo-bench seed001 --quick`` 76 s with the default threads,
    30 s with one).
    """

    def __enter__(self):
        self._ctl = threadpool_limits(limits=1) if threadpool_limits is not None else None
        return self

    def __exit__(self, *exc):
        if self._ctl is not None:
            self._ctl.restore_original_limits()
        return False


def usable_cores() -> int:
    """The number of cores this process may run on (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def can_fork() -> bool:
    return "fork" in mp.get_all_start_methods() and not mp.current_process().daemon


def fork_map(fn, n: int, jobs: int) -> list:
    """``[fn(i) for i in range(n)]`` over ``jobs`` forked processes (see the module's note)."""
    global _TASK
    jobs = min(int(jobs), n)
    if jobs <= 1 or not can_fork():
        return [fn(i) for i in range(n)]
    if _TASK is not None:              # a fork_map inside a task of another (in this process): sequential
        return [fn(i) for i in range(n)]
    _TASK = fn
    try:
        with mp.get_context("fork").Pool(jobs, initializer=_child_init) as pool:
            return pool.map(_run, range(n), chunksize=1)
    finally:
        _TASK = None


def fork_map_follow(fn, n: int, follow, want, jobs: int):
    """``fork_map`` with follow-up work in the same processes: ``results = [fn(i) for i in range(n)]`` and
    ``{key: follow(arg)}`` for the ``(key, arg)`` pairs that ``want(done)`` names, ``done`` being the
    results in so far ({i: result}).  ``want`` runs in this process after each result; a follow-up starts
    as soon as it is named, beside the items still running (``arg`` is sent to the child: it must pickle).

    ``want`` must name a key only once what decides it is in ``done`` (then it names the same keys
    whatever the order the results come in); sequentially it is called once, with every result."""
    global _TASK, _FOLLOW
    jobs = min(int(jobs), max(int(n), 1))
    if jobs <= 1 or not can_fork() or _TASK is not None:
        res = [fn(i) for i in range(n)]
        return res, {k: follow(a) for k, a in want(dict(enumerate(res)))}
    _TASK, _FOLLOW = fn, follow
    q = queue.Queue()
    try:
        with mp.get_context("fork").Pool(jobs, initializer=_child_init) as pool:
            def submit(tag, func, arg):
                pool.apply_async(func, (arg,), callback=lambda r: q.put((tag, r, None)),
                                 error_callback=lambda e: q.put((tag, None, e)))

            for i in range(n):
                submit(("item", i), _run, i)
            done, second, pending = {}, {}, n
            while pending:
                (kind, key), r, err = q.get()
                pending -= 1
                if err is not None:
                    raise err
                if kind == "item":
                    done[key] = r
                    for k, a in want(done):
                        if k not in second:
                            second[k] = None
                            pending += 1
                            submit(("follow", k), _run_follow, a)
                else:
                    second[key] = r
            return [done[i] for i in range(n)], second
    finally:
        _TASK = _FOLLOW = None


__all__ = ["can_fork", "fork_map", "fork_map_follow", "usable_cores"]
