"""feedback: (/piezo/reference, /piezo/u_ff, /piezo/displacement) -> /piezo/u (V) and diagnostics.

Publishes /piezo/u (the amplifier command, always inside the voltage limits), /piezo/u_fb (V),
/piezo/error (µm), /piezo/integral_gain (V/(µm s)) and /piezo/mode (0 FF, 1 FB, 2 FF+PID, 3 FF+PID+UKF;
100 + 10 i_combine + the controller's code for other laws: core.feedback.mode_code), one per sample, so a
bag shows exactly at which sample a switch took effect.  The law is ``controller`` + ``combine`` (or
seed 000's ``mode``), switched at run time between samples (core.cores.apply_runtime).

clock: sim — sample k is computed when the k-th message of all three inputs has arrived.
clock: wall — a fixed-rate timer with the latest values; no new measurement for ``stale_periods``
periods holds the command and reports it.
"""
from __future__ import annotations

from collections import deque

from rclpy.parameter import Parameter

from piezo_control.core.cores import LIMIT_PARAMS, make_feedback, model_limit_defaults
from piezo_control.core.modelfile import load_spec
from piezo_control.ros.nodes.base import PiezoNode, f64_value, run_node



class FeedbackNode(PiezoNode):
    NODE = "feedback"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.core = make_feedback(self.core_params)
        # controller and combine say what runs (a mode given at start sets both)
        law = {"controller": self.core.controller_name, "combine": self.core.combine}
        mirror = [Parameter(k, value=v) for k, v in law.items() if self.p[k] != v]
        if mirror:
            self.set_parameters(mirror)
            self.p.update(law)
        lim = self.core.limits
        self.unit = v = load_spec(self.p["model"]).units["input"]        # V, or kV for seed 004's DEA
        self.get_logger().info(f"command limits u in [{self.core.u_min:g}, {self.core.u_max:g}] {v} "
                               f"(amplifier input {list(lim.amplifier_input_v)} {v}, PEA {list(lim.pea_v)} {v} "
                               f"/ amplifier gain {lim.amplifier_gain:.4g})")
        self.pub_u = self.pub("/piezo/u")
        self.pub_ufb = self.pub("/piezo/u_fb")
        self.pub_e = self.pub("/piezo/error")
        self.pub_ki = self.pub("/piezo/integral_gain")
        self.pub_mode = self.pub("/piezo/mode")
        self._nonfinite_seen = 0
        if self.clock_mode == "sim":
            self.q_ref, self.q_uff, self.q_d = deque(), deque(), deque()
            self.sub("/piezo/reference", lambda raw: self._push(self.q_ref, raw))
            self.sub("/piezo/u_ff", lambda raw: self._push(self.q_uff, raw))
            self.sub("/piezo/displacement", lambda raw: self._push(self.q_d, raw))
        else:
            self.latest = {"r": None, "uff": 0.0, "d": None}
            self.age = 0
            self.stale_count = 0
            self.sub("/piezo/reference", lambda raw: self.latest.__setitem__("r", f64_value(raw)))
            self.sub("/piezo/u_ff", lambda raw: self.latest.__setitem__("uff", f64_value(raw)))
            self.sub("/piezo/displacement", self._on_d_latest)
            self.start_wall_timer(self.on_timer)
        self._started = True

    def default_for(self, spec, declared):
        # the voltage limits are read-only parameters whose defaults come from the model file
        if spec.name in LIMIT_PARAMS:
            return model_limit_defaults(declared["model"])[spec.name]
        return spec.default

    def _push(self, q, raw):
        q.append(f64_value(raw))
        if self.q_ref and self.q_uff and self.q_d:
            self._compute(self.q_ref.popleft(), self.q_uff.popleft(), self.q_d.popleft())

    def _compute(self, r, uff, d):
        u, u_fb, e, ki = self.core.step(r, uff, d)
        if self.core.nonfinite_count != self._nonfinite_seen:
            self._nonfinite_seen = self.core.nonfinite_count
            self.warn_throttled("nan", f"non-finite input held the last command ({self._nonfinite_seen} so far)")
        self.pub_u.send(u)
        self.pub_ufb.send(u_fb)
        self.pub_e.send(e)
        self.pub_ki.send(ki)
        self.pub_mode.send(self.core.mode_code)

    # --- wall: latest value ---------------------------------------------------------------------
    def _on_d_latest(self, raw):
        self.latest["d"] = f64_value(raw)
        self.age = 0

    def on_timer(self):
        self.age += 1
        r, uff, d = self.latest["r"], self.latest["uff"], self.latest["d"]
        if r is None or d is None:
            return
        if self.age > self.p["stale_periods"]:
            self.stale_count += 1
            self.warn_throttled("stale", f"no measurement for {self.age} periods: holding u = {self.core.u:.4g} {self.unit}")
            self.pub_u.send(self.core.u)
            return
        self._compute(r, uff, d)

    def shutdown(self):
        super().shutdown()
        c = self.core
        if c.nonfinite_count or c.saturated_count:
            self.get_logger().info(f"{c.nonfinite_count} non-finite inputs held, {c.saturated_count} commands clamped")


def main(args=None):
    return run_node(FeedbackNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
