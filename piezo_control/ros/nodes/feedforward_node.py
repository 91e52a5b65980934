"""feedforward: /piezo/reference -> /piezo/u_ff (V), /piezo/reference_lead (µm).

Seed 000's phase–hysteresis compensator (piezo_control.core.feedforward).  The lead needs the shape and
frequency being tracked (omega of Eq. 10): they are parameters of this node and, by default, follow
the trajectory node's parameters through /parameter_events.
"""
from __future__ import annotations

from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter

from piezo_control.core.cores import make_feedforward
from piezo_control.ros.nodes.base import PiezoNode, f64_bytes, f64_value, run_node



class FeedforwardNode(PiezoNode):
    NODE = "feedforward"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.core = make_feedforward(self.core_params)
        self.pub_uff = self.pub("/piezo/u_ff")
        self.pub_lead = self.pub("/piezo/reference_lead")
        self.create_subscription(ParameterEvent, "/parameter_events", self.on_param_event, 100)
        if self.clock_mode == "sim":
            self.sub("/piezo/reference", self.on_reference)
        else:
            self.latest = None
            self.sub("/piezo/reference", self.on_reference_latest)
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
        u_ff, r_lead = self.core.step(f64_value(raw))
        self.pub_uff.send(u_ff)
        self.pub_lead.send(r_lead)

    def on_reference_latest(self, raw):
        self.latest = f64_value(raw)

    def on_timer(self):
        if self.latest is not None:
            self.on_reference(f64_bytes(self.latest))

    def shutdown(self):
        super().shutdown()
        if self.core.nonfinite_count:
            self.get_logger().warning(f"{self.core.nonfinite_count} non-finite references held")


def main(args=None):
    return run_node(FeedforwardNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
