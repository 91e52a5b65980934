"""trajectory: publishes /piezo/reference (µm).

clock: sim — one sample per /piezo/displacement message (the plant's reading is the tick), so sample k
of the reference answers reading k.  clock: wall — a fixed-rate wall timer.
"""
from __future__ import annotations

from piezo_control.core.cores import make_trajectory
from piezo_control.ros.nodes.base import PiezoNode, run_node

RUNTIME = ("shape", "amplitude", "offset", "frequency", "steps", "step_time_s", "chirp_start_hz",
           "chirp_duration_s", "harmonics")


class TrajectoryNode(PiezoNode):
    NODE = "trajectory"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.core = make_trajectory(self.core_params)
        self.pub_ref = self.pub("/piezo/reference")
        if self.clock_mode == "sim":
            self.sub("/piezo/displacement", self.on_tick)
        else:
            self.start_wall_timer(self.on_timer)
        self._started = True

    def apply_params(self, changes):
        runtime = {k: v for k, v in changes.items() if k in RUNTIME}
        if len(runtime) != len(changes):
            bad = sorted(set(changes) - set(runtime))
            raise ValueError(f"{', '.join(bad)} cannot change at run time")
        self.core.update(**runtime)   # validates (e.g. frequency below Nyquist) before changing

    def on_tick(self, _raw):
        self.pub_ref.send(self.core.step())

    def on_timer(self):
        self.pub_ref.send(self.core.step())



def main(args=None):
    return run_node(TrajectoryNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
