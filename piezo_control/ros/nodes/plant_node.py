"""plant: /piezo/u (V) -> /piezo/displacement (µm), /piezo/amplified_voltage (V); also /clock.

clock: sim — the plant is the lock-step's tick: once the start barrier of piezo_control.ros.graph holds
(every node of the loop and every recorder present, ready and agreeing on who is there) it publishes
the reading d_0, and then one reading per command received, so one sample goes once around
trajectory -> feedforward -> feedback -> plant.  Simulated time is k / sample_rate_hz; /clock is
published every 10 ms of simulated time (not per sample: that would cost more than the loop).
A steady-clock watchdog reports a stalled graph.
clock: wall — after the same barrier, a fixed-rate wall timer (wall_rate_hz) publishes the latest reading and then advances the
simulated stage, at its own sample_rate_hz, by the wall time elapsed since the previous tick with the
latest command held: the stage moves between two reads as a real one does, whatever the timer does.
"""
from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from rclpy.qos import QoSProfile
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg

from piezo_control.ros import graph
from piezo_control.ros.nodes.base import PiezoNode, f64_value, run_node

from piezo_control.core.plant_factory import make_plant


class PlantNode(PiezoNode):
    NODE = "plant"

    def __init__(self, **kw):
        super().__init__(**kw)
        # clock: wall — the simulated stage still runs at sample_rate_hz; each timer tick advances it by the
        # wall time elapsed since the last tick (as a real stage moves between two DAQ reads)
        self.core = make_plant(dict(self.core_params, sample_rate_hz=self.p["sample_rate_hz"]))
        self.pub_d = self.pub("/piezo/displacement")
        self.pub_U = self.pub("/piezo/amplified_voltage")
        self.pub_clock = self.create_publisher(ClockMsg, "/clock", QoSProfile(depth=10))
        self.recorders = self.p["recorders"]
        self.k = 0
        self.running = False
        self.t_start = None
        self.done = Future()
        self.pause_at = None            # the launcher's hook for exact, deterministic schedules
        self.paused = Future()
        self.u_latest = 0.0
        self.clock_every = max(1, int(round(self.fs * 0.01)))
        self.link.progress = lambda: self.k
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._ready_timer = self.create_timer(0.05, self.try_start, clock=steady)
        self._matched_at = None
        self._waiting = "starting"
        self._t_created = time.monotonic()
        self._last_k, self._last_progress = -1, time.monotonic()
        self.create_timer(0.5, self.watchdog, clock=steady)
        if self.clock_mode == "sim":
            self.sub("/piezo/u", self.on_command)
        else:
            self.sub("/piezo/u", self.on_command_latest)
            self.d, self.U = self.core.initial_output()
            self._t_last, self._substeps, self.stage_time_lost_s = None, 0.0, 0.0
        self._started = True

    # --- start: the barrier of piezo_control.ros.graph ---------------------------------------------
    def try_start(self):
        if self.running or self.link.failure.done():
            return
        wait = graph.barrier(self.link.me(), self.link.alive(), self.recorders)
        if not wait:
            wait = "; ".join(graph.second_writers(graph.LOOP_TOPICS, self.link.view))
        if not wait and time.monotonic() - self._t_created < graph.DISCOVERY_S:
            wait = f"discovery: the first {graph.DISCOVERY_S:g} s"
        if not wait and self.pub_d.get_subscription_count() < self.p["listeners"]:
            wait = f"{self.pub_d.get_subscription_count()} of {self.p['listeners']} extra /piezo/displacement readers"
        if wait:
            self._matched_at, self._waiting = None, wait
            return
        # everyone is ready and agrees on who is there: hold it for SETTLE_S (a late reader flips it back)
        now = time.monotonic()
        if self._matched_at is None:
            self._matched_at = now
            return
        if now - self._matched_at < graph.SETTLE_S:
            return
        self._ready_timer.cancel()
        if self._held:      # no command of this run exists before its start: someone else's
            self.get_logger().warning(f"{len(self._held)} /piezo/u messages arrived before the start: dropped")
            self._held.clear()
        self.running = True
        self.t_start = time.perf_counter()
        self.link.set_state("running")
        peers = sorted(p.node for p in self.link.alive())
        if self.clock_mode == "sim":
            self.get_logger().info(f"lock-step start at {self.fs:g} Hz"
                                   + (f", {self.p['max_samples']} samples" if self.p["max_samples"] else "")
                                   + f" (graph: {', '.join(peers)})")
            d0, U0 = self.core.initial_output()
            self._publish(d0, U0)
        else:
            self.get_logger().info(f"wall-clock start at {self.fs:g} Hz (graph: {', '.join(peers)})")
            self.start_wall_timer(self.on_timer)

    def _publish(self, d, U):
        if self.clock_mode == "sim" and self.k % self.clock_every == 0:
            ns = int(round(self.k * 1e9 / self.fs))
            msg = ClockMsg()
            msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
            self.pub_clock.publish(msg)
        self.pub_d.send(d)
        self.pub_U.send(U)

    def on_command(self, raw):
        if self.done.done():
            return
        d, U = self.core.step(f64_value(raw))     # NaN/inf commands are held by the core
        self.k += 1
        n = self.p["max_samples"]
        if n and self.k >= n:
            self.running = False
            if not self.done.done():
                self.get_logger().info(f"done: {self.k} samples ({self.k / self.fs:.4g} s simulated)")
                self.link.set_state("done")
                self.done.set_result(self.k)
            return
        if self.pause_at is not None and self.k >= self.pause_at:
            self._held = (d, U)
            self.pause_at = None
            self.paused.set_result(self.k)
            return
        self._publish(d, U)

    def resume(self):
        """Continue after a pause (the launcher applied its scheduled parameter changes)."""
        self.paused = Future()
        d, U = self._held
        self._publish(d, U)

    def watchdog(self):
        now = time.monotonic()
        if not self.running:
            if not self.done.done() and now - self._t_created > self.p["watchdog_s"]:
                self.warn_throttled("start", f"waiting to start: {self._waiting}", period_s=self.p["watchdog_s"])
            return
        if self.clock_mode != "sim":
            return
        if self.k != self._last_k:
            self._last_k, self._last_progress = self.k, now
        elif now - self._last_progress > self.p["watchdog_s"] and self.pause_at is None and not self.paused.done():
            self.warn_throttled("stall", f"lock-step graph stalled at sample {self.k}: no /piezo/u for "
                                         f"{now - self._last_progress:.1f} s", period_s=self.p["watchdog_s"])

    # --- wall -------------------------------------------------------------------------------
    def on_command_latest(self, raw):
        self.u_latest = f64_value(raw)

    def on_timer(self):
        self._publish(self.d, self.U)
        now = time.perf_counter()
        fs = self.core.fs
        # simulated samples owed for the elapsed wall time, at most two periods' worth: an executor that
        # fell behind must not be handed more work per tick (the stage time lost is counted)
        per_tick = fs / self.fs
        owed = per_tick if self._t_last is None else (now - self._t_last) * fs
        self._t_last = now
        if owed > 2 * per_tick:
            self.stage_time_lost_s += (owed - 2 * per_tick) / fs
            owed = 2 * per_tick
        self._substeps += owed
        n = int(self._substeps)
        self._substeps -= n
        if n:
            self.d, self.U = self.core.hold(self.u_latest, n)
        self.k += 1


    def shutdown(self):
        super().shutdown()
        if self.clock_mode == "wall" and self.stage_time_lost_s > 0:
            self.get_logger().warning(f"late ticks: {self.stage_time_lost_s * 1e3:.1f} ms of stage time not simulated "
                                      "(more than two periods between ticks)")


def main(args=None):
    return run_node(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
