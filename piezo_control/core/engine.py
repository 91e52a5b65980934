"""The offline engine: the graph's cores in a plain loop, in the lock-step order of the ROS graph.

Sample k: trajectory -> r_k; feed-forward(r_k, d_k) -> (u_ff_k, r_lead_k) (d_k only for a prefilter that
adapts to the loop); feedback(r_k, u_ff_k, d_k) -> u_k, ...;
plant(u_k) -> d_{k+1}.  Scheduled parameter changes apply before sample k = round(at_s * fs), which is
where the ROS graph applies a change that arrives between samples.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from piezo_control.core.cores import apply_runtime, check_graph, make_feedback, make_feedforward, make_trajectory
from piezo_control.core.params import SIGNALS, spec_map
from piezo_control.core.scenario import Scenario

from piezo_control.core.plant_factory import make_plant

TOPICS = SIGNALS       # topic names without /piezo/


@dataclass
class Recording:
    fs: float
    signals: dict          # topic (without /piezo/) -> array of N samples; sample j is at t = j / fs
    wall_s: float = 0.0
    status: dict = field(default_factory=dict)   # the laws' own one-line states at the end ("prefilter": ...)

    @property
    def n(self) -> int:
        return len(self.signals["reference"])

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.n) / self.fs


class GraphCores:
    """The four cores wired as in the ROS graph, with parameter changes applied like the nodes do."""

    def __init__(self, sc: Scenario):
        p = sc.params
        self.p = {n: dict(v) for n, v in p.items()}
        check_graph(self.p)
        self.traj = make_trajectory(p["trajectory"])
        self.ff = make_feedforward(p["feedforward"])
        self.fb = make_feedback(p["feedback"])
        self.p["feedback"].update(controller=self.fb.controller_name, combine=self.fb.combine)
        self.plant = make_plant(p["plant"])
        self.d, self.U = self.plant.initial_output()

    def set_param(self, node: str, name: str, value):
        """A run-time change, as the node applies it (cores.apply_runtime, from the spec table)."""
        core = {"trajectory": self.traj, "feedforward": self.ff, "feedback": self.fb}.get(node)
        if core is None:
            raise ValueError(f"{node}.{name} cannot change at run time")
        value = spec_map(node)[name].check(value)
        self.p[node].update(apply_runtime(node, core, self.p[node], {name: value}))
        if node == "trajectory" and name in ("shape", "frequency"):
            # the feed-forward follows the trajectory's shape and frequency (its /parameter_events)
            follow = {"trajectory_shape": self.traj.spec.shape, "trajectory_frequency": self.traj.spec.frequency}
            self.p["feedforward"].update(apply_runtime("feedforward", self.ff, self.p["feedforward"], follow))

    def step(self):
        r = self.traj.step()
        d, U = self.d, self.U
        u_ff, r_lead = self.ff.step(r, d)
        u, u_fb, e, ki = self.fb.step(r, u_ff, d)
        mode = self.fb.mode_code
        self.d, self.U = self.plant.step(u)
        return r, r_lead, u_ff, u, u_fb, e, ki, mode, d, U


def run_scenario(sc: Scenario, progress: bool = False) -> Recording:
    g = GraphCores(sc)
    n = sc.n_samples
    out = np.empty((n, len(TOPICS)))
    pending = list(sc.schedule)
    t0 = time.perf_counter()
    it = range(n)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="piezo-sim", unit="sample", unit_scale=True, mininterval=0.5)
    for k in it:
        while pending and pending[0].sample(sc.fs) <= k:
            c = pending.pop(0)
            g.set_param(c.node, c.param, c.value)
        out[k] = g.step()
    wall = time.perf_counter() - t0
    return Recording(sc.fs, {name: out[:, i].copy() for i, name in enumerate(TOPICS)}, wall,
                     {"prefilter": g.ff.prefilter.status})

