"""tools.parallel.fork_map: the same results as the sequential map, in order, from other processes; and
piezo-diagnose's candidates fitted in two processes give the same diagnosis as in one."""
import multiprocessing as mp
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from piezo_control.core.modelfile import load_model
from piezo_control.tools.diagnose.engine import Options, diagnose
from piezo_control.tools.diagnose.synth import record, two_part
from piezo_control.tools.parallel import can_fork, fork_map, fork_map_follow

pytestmark = pytest.mark.skipif(not can_fork(), reason="needs the fork start method")


def test_fork_map_is_the_sequential_map_in_order_from_children():
    data = np.arange(7.0) ** 2          # inherited by the fork, never pickled to the children
    out = fork_map(lambda i: (i, float(data[i]), os.getpid()), 7, 2)
    assert [o[:2] for o in out] == [(i, float(i * i)) for i in range(7)]
    assert {o[2] for o in out} - {os.getpid()}, "no item ran in a child process"


def test_fork_map_sequential_for_one_job_one_item_and_nested():
    assert {p for p in fork_map(lambda i: os.getpid(), 3, 1)} == {os.getpid()}
    assert fork_map(lambda i: os.getpid(), 1, 2) == [os.getpid()]
    # a map inside an item runs in that item's process (no pool of pools)
    inner = fork_map(lambda i: fork_map(lambda j: os.getpid(), 2, 2), 2, 2)
    for pids in inner:
        assert len(set(pids)) == 1


def _groups_done(groups):
    """want(): a group's follow-up once every item of it is in, with the group's largest result."""
    def want(done):
        return [(g, max(done[i] for i in idx)) for g, idx in groups.items() if all(i in done for i in idx)]
    return want


def test_fork_map_follow_runs_the_named_follow_ups_beside_the_items():
    groups = {"a": [0, 1, 2], "b": [3], "c": [4, 5]}
    slow = {0: 0.3, 4: 0.2}             # results come in out of order
    item = lambda i: (time.sleep(slow.get(i, 0.0)), i * 10)[1]
    follow = lambda v: (v + 1, os.getpid())
    res, fol = fork_map_follow(item, 6, follow, _groups_done(groups), 2)
    seq, fol1 = fork_map_follow(item, 6, follow, _groups_done(groups), 1)
    assert res == seq == [0, 10, 20, 30, 40, 50]
    assert {k: v[0] for k, v in fol.items()} == {k: v[0] for k, v in fol1.items()} == {"a": 21, "b": 31, "c": 51}
    assert {v[1] for v in fol.values()} - {os.getpid()}, "no follow-up ran in a child process"
    assert {v[1] for v in fol1.values()} == {os.getpid()}


def test_fork_map_follow_raises_a_follow_ups_error():
    def follow(v):
        raise ValueError(f"follow-up of {v} failed")
    with pytest.raises(ValueError, match="follow-up of 2 failed"):
        fork_map_follow(lambda i: i, 3, follow, lambda done: [("x", 2)] if 2 in done else [], 2)


def _boom(i):
    if i == 2:
        raise ValueError("item 2 failed")
    return i


def test_fork_map_raises_the_items_error():
    with pytest.raises(ValueError, match="item 2 failed"):
        fork_map(_boom, 4, 2)


def test_fork_map_inside_a_daemonic_worker_runs_there():
    ctx = mp.get_context("fork")
    with ctx.Pool(1) as pool:
        pids, worker = pool.apply(_in_worker)
    assert set(pids) == {worker}


def _in_worker():
    return fork_map(lambda i: os.getpid(), 3, 2), os.getpid()


def test_diagnosis_in_two_processes_equals_one():
    fs = 10000.0
    m = load_model("model_seed000_nominal.yaml")
    m["sample_rate_hz"] = fs
    rec = record(m, [{"type": "creep", "gains": [0.01, 0.01], "time_constants_s": [0.02, 0.3]}], two_part(fs, 2.0, 0),
                 fs, 0.004, seed=4)
    r1, a1, _ = diagnose(rec, m, Options(jobs=1))
    r2, a2, _ = diagnose(rec, m, Options(jobs=2))
    assert [f["effect"] for f in r1["findings"]] == [f["effect"] for f in r2["findings"]] == ["creep"]
    for c1, c2 in zip(r1["candidates"], r2["candidates"]):
        assert [(x["effect"], x["variant"], x["accepted"]) for x in c1["candidates"]] == \
               [(x["effect"], x["variant"], x["accepted"]) for x in c2["candidates"]]
    # the same arithmetic, except BLAS's summation order (one thread in each child): agreement far below the
    # noise floor (4 nm) and the fits' own precision
    for f1, f2 in zip(r1["findings"], r2["findings"]):
        assert f1["heldout_rmse_after"] == pytest.approx(f2["heldout_rmse_after"], rel=1e-9)
        for k, v in f1["parameters"].items():
            assert v["value"] == pytest.approx(f2["parameters"][k]["value"], rel=1e-7, abs=1e-12)
    assert r1["final"]["heldout_rmse_um"] == pytest.approx(r2["final"]["heldout_rmse_um"], rel=1e-9)


def _ctrl_c_once_children_run(command, argv, n_children, settle_s=0.0):
    """Start a console script in its own session, wait until it has ``n_children`` child processes (plus
    ``settle_s``), send SIGINT to its whole process group (a terminal's Ctrl-C); within 10 s it must be
    gone.  Returns (exit code, stderr, the children seen)."""
    exe = shutil.which(command) or str(Path(sys.executable).parent / command)
    p = subprocess.Popen([exe, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        proc = psutil.Process(p.pid)
        deadline = time.monotonic() + 120
        kids = []
        while time.monotonic() < deadline and p.poll() is None and len(kids) < n_children:
            kids = proc.children()
            time.sleep(0.05)
        assert len(kids) >= n_children, f"{command}: the work never ran in child processes"
        time.sleep(settle_s)
        err = _ctrl_c(p, within_s=10)
    finally:
        _kill(p)
    return p.returncode, err, kids


def _ctrl_c(p, within_s):
    """SIGINT to ``p``'s process group (a terminal's Ctrl-C); it must be gone within ``within_s``.  Its stderr."""
    t0 = time.monotonic()
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert time.monotonic() - t0 < within_s
    return err


def _kill(p):
    if p.poll() is None:
        p.kill()
        p.wait()


def _none_left(kids):
    time.sleep(0.5)
    return not [k for k in kids if k.is_running() and k.status() != psutil.STATUS_ZOMBIE]


def test_ctrl_c_during_the_fits_stops_at_once_with_one_line(tmp_path):
    """SIGINT while the candidates are fitted in two processes: exit 130 within seconds, one line on stderr,
    no traceback (from the parent or a child), no DIR, no child left."""
    from piezo_control.core.modelfile import dump_model

    fs = 10000.0
    m = load_model("model_seed000_nominal.yaml")
    m["sample_rate_hz"] = fs
    rec = record(m, [{"type": "creep", "gains": [0.01, 0.01], "time_constants_s": [0.02, 0.3]}], two_part(fs, 4.0, 0),
                 fs, 0.004, seed=4)
    np.savetxt(tmp_path / "rec.csv", np.column_stack([rec.t, rec.u, rec.d]), delimiter=",", header="t,u,d", comments="")
    dump_model(m, tmp_path / "m.yaml")
    out = tmp_path / "out"
    rc, err, kids = _ctrl_c_once_children_run(
        "piezo-diagnose", [str(tmp_path / "rec.csv"), "--model", str(tmp_path / "m.yaml"), "--out", str(out), "--jobs", "2"], 1)
    assert rc == 130, err
    assert err.strip().splitlines() == ["piezo-diagnose: interrupted: nothing written"], err
    assert not out.exists()
    assert _none_left(kids)


def test_ctrl_c_stops_piezo_bench_and_its_case_processes(tmp_path):
    """piezo-bench diagnose runs its cases over fork_map: Ctrl-C once they run gives exit 130, one line, no
    traceback, no case process left, no output written."""
    out = tmp_path / "out"
    rc, err, kids = _ctrl_c_once_children_run(
        "piezo-bench", ["diagnose", "--truth", "independent", "--quick", "--effects", "creep,time_delay",
                        "--stages", "bw_tustin", "--jobs", "2", "--out", str(out)], 2, settle_s=1.0)   # inside the cases
    assert rc == 130, err
    assert err.strip().splitlines() == ["piezo-bench: interrupted"], err
    assert not (out / "diagnose.json").exists()
    assert _none_left(kids)


def test_a_command_whose_teardown_blocks_after_ctrl_c_still_ends_with_its_one_line(tmp_path):
    """The watchdog of cli_util.Interrupt: a command that catches Ctrl-C but then blocks (as a pool's teardown
    can, on a worker killed while it held the queue's lock) is ended grace_s later with exit 130, its line
    printed once, and its child processes killed."""
    script = tmp_path / "blocks.py"
    script.write_text(
        "import multiprocessing as mp, sys, time\n"
        "from piezo_control.tools.cli_util import Interrupt\n"
        "def child():\n"
        "    import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); time.sleep(600)\n"
        "with Interrupt('blocks: interrupted', grace_s=1.0) as stop:\n"
        "    c = mp.get_context('fork').Process(target=child, daemon=True); c.start()\n"
        "    print(c.pid, flush=True)\n"
        "    try:\n"
        "        time.sleep(600)\n"
        "    except KeyboardInterrupt:\n"
        "        stop.say()\n"
        "        time.sleep(600)          # the blocked teardown\n")
    p = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        child = int(p.stdout.readline())
        time.sleep(0.5)
        err = _ctrl_c(p, within_s=5)
    finally:
        _kill(p)
    assert p.returncode == 130
    assert err.strip().splitlines() == ["blocks: interrupted"], err
    time.sleep(0.3)
    assert not psutil.pid_exists(child) or psutil.Process(child).status() == psutil.STATUS_ZOMBIE
