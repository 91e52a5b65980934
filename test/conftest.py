"""Shared test helpers for piezo_control.

``ros_domain`` is a DDS domain id that no other live test on this host holds (see ``DomainLock``),
kept from the test's set-up to its tear-down.
``ros_env`` gives an environment for ROS child processes: the test's domain, localhost-only discovery
and this venv as the only ament prefix.
``ros_context`` is an in-process rclpy context on the test's domain, shut down after the test.
A test that uses both gets one domain for both.  The pytest process itself also runs on a domain of
its own for the whole session (``ROS_DOMAIN_ID`` in ``os.environ``), so a test that starts ROS from
the environment without these fixtures is isolated too.
``stop_process`` (``from conftest import stop_process``) stops a child gently.
"""

import errno
import fcntl
import os
import random
import signal
import subprocess
import sys
import time

import pytest

# The suite's commands start as from a terminal, where SIGINT has its default action.  A suite run as a
# background job of a non-interactive shell inherits SIGINT ignored, exec keeps an ignored signal for
# every child, and a Ctrl-C test would then see its command run to the end (exit 0, not 130).
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# Domain ids are shared by every process on the host.  A domain is taken by an exclusive flock(2) on
# LOCK_DIR/<id>.lock: the kernel drops it when the holder closes the file or dies, so a crashed or
# killed pytest never leaves a domain taken, and two pytest processes (two `make test` at once, or a
# CI job beside a developer's run) can never hand out the same domain at the same time.
LOCK_DIR = '/tmp/piezo_control_domains'
# Fast DDS with its default port mapping (7400 + 250 * id + ...) allows ids 0..232.  0 is everyone's
# default and the Makefile gives the processes it starts itself (make demo, make bench) a random id
# in 1..100 without a lock, so the tests stay in 101..232: 132 ids, two held per pytest process at a
# time (the session's and the running test's).
DOMAIN_IDS = range(101, 233)
# how long to wait for a free id when all 132 are held before failing the test with a reason
ACQUIRE_TIMEOUT_S = 120.0


class DomainLock:
    """An exclusive, host-wide hold on one ROS domain id; ``release()`` (or process exit) frees it."""

    def __init__(self, owner, ids=DOMAIN_IDS, timeout_s=ACQUIRE_TIMEOUT_S):
        os.makedirs(LOCK_DIR, exist_ok=True)
        try:
            os.chmod(LOCK_DIR, 0o1777)        # other users' test runs share the ids (sticky, like /tmp)
        except PermissionError:
            pass                              # made by another user, who opened it up
        deadline = time.monotonic() + timeout_s
        while True:
            order = list(ids)
            # no two runs walk the ids in the same order (the OS's entropy: a test that seeds the
            # module-level random must not make every pytest process try the same ids first)
            random.SystemRandom().shuffle(order)
            for domain in order:
                fd = self._try(domain)
                if fd is not None:
                    self.domain, self._fd = domain, fd
                    self._note(owner)
                    return
            if time.monotonic() > deadline:
                raise RuntimeError(f'no free ROS domain id in {ids.start}..{ids.stop - 1}: every '
                                   f'{LOCK_DIR}/<id>.lock is held by a live process')
            time.sleep(0.2)

    @staticmethod
    def _try(domain):
        path = os.path.join(LOCK_DIR, f'{domain}.lock')
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except PermissionError:
            try:                              # another user's file: flock needs no write access
                fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
            except OSError:
                return None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                return None                   # held by a live test
            raise
        return fd

    def _note(self, owner):
        """Who holds it, for a person looking at the lock files (the lock itself is the flock)."""
        try:
            os.ftruncate(self._fd, 0)
            os.pwrite(self._fd, f'{os.getpid()} {owner}\n'.encode(), 0)
        except OSError:
            pass                              # opened read-only

    def release(self):
        if self._fd is not None:
            os.close(self._fd)                # closing the descriptor drops the flock
            self._fd = None


@pytest.fixture(scope='session', autouse=True)
def session_ros_domain():
    """The pytest process's own domain, in os.environ for the whole session (what anything that
    starts ROS from the environment, in this process or a child, uses)."""
    lock = DomainLock(f'pytest session {" ".join(sys.argv[1:])}'[:200])
    saved = {k: os.environ.get(k) for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    os.environ['ROS_DOMAIN_ID'] = str(lock.domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    try:
        yield lock.domain
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        lock.release()


@pytest.fixture
def ros_domain(request):
    """A domain id held for this test alone (set-up to tear-down), host-wide."""
    lock = DomainLock(request.node.nodeid)
    try:
        yield lock.domain
    finally:
        lock.release()


@pytest.fixture
def ros_env(ros_domain):
    """A copy of os.environ suitable for starting ROS 2 processes in a test."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(ros_domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    # The ROS wheels do not set AMENT_PREFIX_PATH; the venv is itself an ament
    # prefix (share/ament_index/...), so point there and at nothing else (an
    # inherited /opt/ros/... prefix would mix another ROS build into the test).
    env['AMENT_PREFIX_PATH'] = sys.prefix
    # Let each child Python run the wheels' LD_LIBRARY_PATH bootstrap for its
    # own prefix instead of trusting the guard inherited from this process.
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    return env


@pytest.fixture
def ros_context(monkeypatch, ros_domain):
    """An rclpy context in this process on the test's domain, localhost only; shut down afterwards."""
    import rclpy
    monkeypatch.setenv('ROS_DOMAIN_ID', str(ros_domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        yield ctx
    finally:
        rclpy.shutdown(context=ctx)


def stop_process(p, timeout=10, group=False):
    """Stop Popen ``p``: SIGINT, then SIGTERM, then SIGKILL, waiting ``timeout`` s each.

    SIGINT first lets rclpy shut down cleanly; Fast DDS leaves shared-memory
    files in /dev/shm behind when a participant is killed hard.  With
    ``group=True`` the signals go to the process group (start it with
    ``start_new_session=True``).  Returns the exit code.
    """
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if p.poll() is not None:
            break
        try:
            if group:
                os.killpg(p.pid, sig)
            else:
                p.send_signal(sig)
        except ProcessLookupError:
            break
        try:
            p.wait(timeout=timeout)
            break
        except subprocess.TimeoutExpired:
            continue
    return p.wait()


@pytest.fixture(scope="session")
def seed003_nominal():
    """(model dict, identification) of ``seed003_model.nominal_model()``, identified once per session (the
    differential evolution takes ~35 s; the Table 1 test and the shipped-model test both need it)."""
    from piezo_control.tools.seed003_model import nominal_model
    return nominal_model()


@pytest.fixture
def graph_equals_offline(ros_env, tmp_path):
    """``check(cfg, overrides, topics, n)``: ``piezo-launch CFG OVERRIDES --processes`` (the nodes over DDS)
    records, on each of ``topics``, the offline engine's ``n`` samples of the same scenario to 1e-9;
    returns (bag, offline record)."""
    import subprocess
    from pathlib import Path
    import numpy as np
    from piezo_control.core.engine import run_scenario
    from piezo_control.core.scenario import load_scenario
    from piezo_control.tools.bag import read_bag
    repo = Path(__file__).resolve().parents[1]

    def check(cfg, overrides, topics, n):
        p = subprocess.run([str(Path(sys.executable).parent / "piezo-launch"), str(cfg), *overrides, "--processes",
                            "--out", str(tmp_path)], env=ros_env, cwd=repo, capture_output=True, text=True,
                           timeout=240)
        assert p.returncode == 0, p.stdout[-1000:] + p.stderr[-2000:]
        bag = read_bag(tmp_path / "bag")
        rec = run_scenario(load_scenario([cfg], overrides))
        assert rec.n == n
        for topic in topics:
            y = bag[f"/piezo/{topic}"].values
            assert len(y) == rec.n, topic
            assert np.max(np.abs(y - rec.signals[topic])) <= 1e-9, topic
        return bag, rec

    return check
