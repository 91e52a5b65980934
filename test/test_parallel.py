"""tools.parallel.fork_map: the same results as the sequential map, in order, from other processes; and
piezo-diagnose's candidates fitted in two processes give the same diagnosis as in one."""
import multiprocessing as mp
import os

import numpy as np
import pytest

from piezo_control.core.modelfile import load_model
from piezo_control.tools.diagnose.engine import Options, diagnose
from piezo_control.tools.diagnose.synth import record, two_part
from piezo_control.tools.parallel import can_fork, fork_map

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
