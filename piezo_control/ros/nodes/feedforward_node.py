"""feedforward: /piezo/reference -> /piezo/u_ff (V), /piezo/reference_lead (µm).

Seed 000's phase–hysteresis compensator (piezo_control.core.feedforward).  The lead needs the shape and
frequency being tracked (omega of Eq. 10): they are parameters of this node and, by default, follow
the trajectory node's parameters through /parameter_events.

A prefilter that adapts to the loop (seed 004's ``fxnlms``) also reads /piezo/displacement: in clock:
sim, sample k is computed when the k-th reference and the k-th displacement have both arrived (d_k is
the plant's reading before command k, so it is always there first or soon: no cycle); in clock: wall,
with the latest reading.  The node announces the extra topic it reads, and the start barrier waits for
it to be matched like any other.  A frozen adaptation (its divergence detector) is logged once.
"""
from __future__ import annotations

from collections import deque

from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter

from piezo_control.core.cores import make_feedforward
from piezo_control.ros.nodes.base import PiezoNode, f64_value, run_node



class FeedforwardNode(PiezoNode):
    NODE = "feedforward"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.core = make_feedforward(self.core_params)
        self.pub_uff = self.pub("/piezo/u_ff")
        self.pub_lead = self.pub("/piezo/reference_lead")
        self.create_subscription(ParameterEvent, "/parameter_events", self.on_param_event, 100)
        self.measured = self.core.needs_measurement
        self._status = "ok"
        if self.clock_mode == "sim" and self.measured:
            self.q_ref, self.q_d = deque(), deque()
            self.sub("/piezo/reference", lambda raw: self._push(self.q_ref, raw))
            self.sub("/piezo/displacement", lambda raw: self._push(self.q_d, raw))
        elif self.clock_mode == "sim":
            self.sub("/piezo/reference", self.on_reference)
        else:
            self.latest, self.latest_d = None, None
            self.sub("/piezo/reference", self.on_reference_latest)
            if self.measured:
                self.sub("/piezo/displacement", self.on_displacement_latest)
            self.start_wall_timer(self.on_timer)
        self._started = True

    def on_param_event(self, ev: ParameterEvent):
        if ev.node.lstrip("/") != self.p["trajectory_node"].lstrip("/") and not ev.node.endswith("/" + self.p["trajectory_node"]):
            return
        follow = {"shape": "trajectory_shape", "frequency": "trajectory_frequency"}
        updates = []
        for prm in list(ev.changed_parameters) + list(ev.new_parameters):
            if prm.name in follow:
                v = prm.value.string_value if prm.name == "shape" else prm.value.double_value
                updates.append(Parameter(follow[prm.name], value=v))
        if updates:
            self.set_parameters(updates)

    def on_reference(self, raw):
        self._compute(f64_value(raw), None)

    def _push(self, q, raw):
        q.append(f64_value(raw))
        if self.q_ref and self.q_d:
            self._compute(self.q_ref.popleft(), self.q_d.popleft())

    def _compute(self, r, d):
        u_ff, r_lead = self.core.step(r, d)
        self.pub_uff.send(u_ff)
        self.pub_lead.send(r_lead)
        if self.measured:
            st = self.core.prefilter.status
            if st != self._status:
                self._status = st
                self.get_logger().warning(f"prefilter {self.core.prefilter_name}: {st}")

    def on_reference_latest(self, raw):
        self.latest = f64_value(raw)

    def on_displacement_latest(self, raw):
        self.latest_d = f64_value(raw)

    def on_timer(self):
        if self.latest is None or (self.measured and self.latest_d is None):
            return
        self._compute(self.latest, self.latest_d)

    def shutdown(self):
        super().shutdown()
        if self.core.nonfinite_count:
            self.get_logger().warning(f"{self.core.nonfinite_count} non-finite references held")


def main(args=None):
    return run_node(FeedforwardNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
