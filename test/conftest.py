"""Shared test helpers for piezo_control.

``ros_env`` gives an environment for ROS child processes: a random domain,
localhost-only discovery and this venv as the only ament prefix.
``ros_context`` is an in-process rclpy context on a random domain, shut down after the test.
``stop_process`` (``from conftest import stop_process``) stops a child gently.
"""

import os
import random
import signal
import subprocess
import sys

import pytest


@pytest.fixture
def ros_env():
    """A copy of os.environ suitable for starting ROS 2 processes in a test."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(random.randint(1, 100))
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
def ros_context(monkeypatch):
    """An rclpy context in this process on a random domain, localhost only; shut down afterwards."""
    import rclpy
    monkeypatch.setenv('ROS_DOMAIN_ID', str(random.randint(1, 100)))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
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
