"""trajectory: publishes /piezo/reference (in the output unit of its model parameter's file: µm by default).

clock: sim — one sample per /piezo/displacement message (the plant's reading is the tick), so sample k
of the reference answers reading k.  clock: wall — a fixed-rate wall timer.
"""
from __future__ import annotations

from piezo_control.core.cores import make_trajectory
from piezo_control.ros.nodes.base import PiezoNode, run_node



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

    def on_tick(self, _raw):
        self.pub_ref.send(self.core.step())

    def on_timer(self):
        self.pub_ref.send(self.core.step())



def main(args=None):
    return run_node(TrajectoryNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
