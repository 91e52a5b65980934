"""The start/stop protocol's decisions (piezo_control.ros.graph), without DDS: a fake graph view answers what
rclpy would, so each race of the start-up can be set up exactly."""
import pytest

from piezo_control.ros import graph
from piezo_control.ros.graph import Endpoint, Peer, barrier, conflicts, endpoint_problems, parse_status, status_text
from piezo_control.ros.nodes.recorder_node import TopicCount, completeness


class View:
    """subscriptions/publishers: topic -> [Endpoint]; matched: topic -> count (our side)."""

    def __init__(self, subs=None, pubs=None, readers=None, writers=None):
        self.s, self.p = subs or {}, pubs or {}
        self.r, self.w = readers or {}, writers or {}

    def subscriptions(self, t):
        return self.s.get(t, [])

    def publishers(self, t):
        return self.p.get(t, [])

    def matched_readers(self, t):
        return self.r.get(t, 0)

    def matched_writers(self, t):
        return self.w.get(t, 0)

    def count_publishers(self, t):
        return len(self.p.get(t, []))


def peer(nonce, role, state="ready", peers=(), reads=(), writes=(), node=None, sent=None):
    return Peer(nonce=nonce, roles=(role,), node=node or f"/{role}", endpoints=node or f"/{role}", pid=1,
                state=state, seen_s=0.0, peers=tuple(peers), reads=tuple(reads), writes=tuple(writes),
                sent=sent or {})


def graph_of(state="ready", recorder=True):
    ps = [peer("t", "trajectory", state, reads=["/piezo/displacement"], writes=["/piezo/reference"]),
          peer("f", "feedforward", state, reads=["/piezo/reference"], writes=["/piezo/u_ff", "/piezo/reference_lead"]),
          peer("b", "feedback", state, reads=["/piezo/reference", "/piezo/u_ff", "/piezo/displacement"],
               writes=["/piezo/u"]),
          peer("p", "plant", state, reads=["/piezo/u"], writes=["/piezo/displacement"])]
    if recorder:
        ps.append(peer("r", "recorder", state, reads=list(graph.WRITER), node="/_recorder_sink"))
    everyone = tuple(p.nonce for p in ps)
    for p in ps:
        p.peers = everyone
    return ps


def test_status_round_trip_and_foreign_strings_ignored():
    text = status_text("n1", ("feedback",), "/feedback", "/feedback", "stopped", peers=["b", "a"],
                       sent={"/piezo/u": 7}, k=3, reads=["/piezo/u_ff"], writes=["/piezo/u"])
    p = parse_status(text, 12.5)
    assert (p.nonce, p.roles, p.state, p.sent, p.k, p.peers, p.reads, p.writes, p.seen_s) == \
        ("n1", ("feedback",), "stopped", {"/piezo/u": 7}, 3, ("a", "b"), ("/piezo/u_ff",), ("/piezo/u",), 12.5)
    assert parse_status("hello", 0.0) is None and parse_status('{"nonce": 1}', 0.0) is None


def test_barrier_holds_only_when_everyone_is_ready_and_agrees():
    ps = graph_of()
    me, others = ps[3], [p for p in ps if p.nonce != "p"]
    assert barrier(me, others, recorders=1) == ""
    # a missing recorder, a node still waiting, a node that has not seen everyone yet
    assert "0 of 1 recorders" in barrier(me, others[:3], recorders=1)
    ps2 = graph_of()
    ps2[2].state, ps2[2].waiting_for = "waiting", "/piezo/u: 0 of 2 readers matched"
    assert "0 of 2 readers matched" in barrier(ps2[3], ps2[:3] + ps2[4:], recorders=1)
    ps3 = graph_of()
    ps3[0].peers = ("t", "f", "b", "p")          # the trajectory has not heard the recorder yet
    assert "has not seen every peer" in barrier(ps3[3], ps3[:3] + ps3[4:], recorders=0)
    # no trajectory at all
    assert "no trajectory" in barrier(me, others[1:], recorders=1)


def test_barrier_refuses_nodes_of_another_running_graph():
    ps = graph_of(state="running")
    me = peer("p2", "plant", "ready")
    others = [p for p in ps if p.nonce != "p"]
    for p in others:
        p.peers = tuple(q.nonce for q in others) + ("p2",)
    me.peers = tuple(p.nonce for p in others)
    assert "already running with another plant" in barrier(me, others, recorders=0)


def test_conflicts_name_a_second_graph():
    ps = graph_of() + [peer("t2", "trajectory", node="/trajectory")]
    c = conflicts(ps)
    assert len(c) == 1 and "2 trajectory nodes" in c[0] and "another graph shares ROS_DOMAIN_ID" in c[0]
    assert conflicts(graph_of() + [peer("r2", "recorder")]) == []          # two recorders are fine
    # a running graph is not stopped by a newcomer that has not started; two running ones conflict
    running = graph_of(state="running")
    assert conflicts(running + [peer("p2", "plant", "waiting")], running_only=True) == []
    assert len(conflicts(running + [peer("p2", "plant", "waiting")])) == 1
    assert len(conflicts(running + [peer("p2", "plant", "running")], running_only=True)) == 1


def test_endpoint_problems_writer_side_waits_for_every_discovered_reader():
    ps = graph_of()
    traj = ps[0]
    ok = View(subs={"/piezo/reference": [Endpoint("/feedforward", True), Endpoint("/feedback", True),
                                          Endpoint("/_recorder_sink", True)]},
              pubs={"/piezo/displacement": [Endpoint("/plant", True)]},
              readers={"/piezo/reference": 3}, writers={"/piezo/displacement": 1})
    assert endpoint_problems("t", ["/piezo/reference"], ["/piezo/displacement"], ps, ok) == []
    # a stray `ros2 topic echo` the writer has not matched yet: wait for it too
    stray = View(subs={"/piezo/reference": ok.s["/piezo/reference"] + [Endpoint("/echo", True)]},
                 pubs=ok.p, readers={"/piezo/reference": 3}, writers=ok.w)
    assert "3 of 4 readers matched" in endpoint_problems("t", ["/piezo/reference"], ["/piezo/displacement"], ps,
                                                          stray)[0]
    # ... unless it cannot match (a transient-local reader of a volatile writer)
    stray.s["/piezo/reference"][-1] = Endpoint("/echo", False)
    assert endpoint_problems("t", ["/piezo/reference"], ["/piezo/displacement"], ps, stray) == []
    # the stray fills the count, but the feedback's reader is not discovered yet: not ready (the race
    # that a count alone would let through)
    race = View(subs={"/piezo/reference": [Endpoint("/feedforward", True), Endpoint("/_recorder_sink", True),
                                            Endpoint("/echo", True)]},
                pubs=ok.p, readers={"/piezo/reference": 3}, writers=ok.w)
    assert any("no reader of /feedback" in x
               for x in endpoint_problems("t", ["/piezo/reference"], ["/piezo/displacement"], ps, race))
    assert traj.roles == ("trajectory",)


def test_endpoint_problems_reader_side():
    ps = graph_of()
    v = View(pubs={"/piezo/u": [Endpoint("/feedback", True)]}, writers={"/piezo/u": 0})
    assert endpoint_problems("p", [], ["/piezo/u"], ps, v) == ["/piezo/u: 0 of 1 writers matched"]
    v.w["/piezo/u"] = 1
    assert endpoint_problems("p", [], ["/piezo/u"], ps, v) == []
    assert "no feedback announced" in endpoint_problems("p", [], ["/piezo/u"], ps[:2], v)[0]
    # a driver's extra topic outside the graph: nothing to wait for
    assert endpoint_problems("r", [], ["/piezo/extra"], ps, View()) == []


def test_second_writer_on_a_loop_topic():
    v = View(pubs={"/piezo/u": [Endpoint("/feedback", True), Endpoint("/feedback", True)]})
    assert "2 writers" in graph.second_writers(["/piezo/u"], v)[0]
    assert graph.second_writers(["/piezo/u_fb"], View(pubs={"/piezo/u_fb": [Endpoint("/a", True)] * 2})) == []


def test_topic_count_gaps_and_interleaving():
    c = TopicCount()
    c.take([1, 2, 3])
    c.take([5, 6])
    assert (c.recorded, c.first_seq, c.last_seq, c.gaps, c.lost) == (5, 1, 6, 1, 1)
    c.rmw_lost = 3                      # the RMW saw more (e.g. the last ones, which no gap shows)
    assert c.lost == 3
    d = TopicCount()
    d.take([1, 2, 1, 3])                # two writers
    assert d.interleaved and d.lost == 0


def test_completeness_compares_with_the_final_counts():
    c = TopicCount()
    c.take(list(range(1, 101)))
    rep = completeness({"/piezo/u": c}, {"/piezo/u": [(100, True)]}, [])
    assert rep["complete"] and rep["topics"]["/piezo/u"]["sent"] == 100
    rep = completeness({"/piezo/u": c}, {"/piezo/u": [(101, True)]}, [])
    assert not rep["complete"] and "100 of 101 samples recorded" in rep["problems"][0]
    rep = completeness({"/piezo/u": c}, {"/piezo/u": [(150, False)]}, [])     # a killed writer
    assert not rep["complete"] and "at least 150 sent" in rep["problems"][0]
    rep = completeness({"/piezo/u": c}, {"/piezo/u": [(90, False)]}, [])      # still running
    assert rep["complete"] and "not final" in rep["notes"][0]
    rep = completeness({"/piezo/u": c}, {}, ["2 plant nodes ..."])
    assert not rep["complete"]


def test_period_counter_quantiles_from_its_histogram(monkeypatch):
    """The wall timers' period report: p50/p99 from a fixed-size histogram agree with numpy's percentiles
    of the same periods to the bin width (0.05 %), the late ticks are counted as missed periods."""
    import numpy as np
    import piezo_control.ros.nodes.base as base
    clock = [0.0]
    monkeypatch.setattr(base.time, "perf_counter", lambda: clock[0])
    m = base.MissedPeriodCounter(0.001)
    rng = np.random.default_rng(1)
    dts = 0.001 * (1 + np.abs(rng.normal(0, 0.03, 30000)))
    dts[::500] = 0.003                      # 60 ticks two periods late
    for dt in dts:
        m.tick()
        clock[0] += dt
    ticks_t = np.concatenate(([0.0], np.cumsum(dts)))[:-1]
    keep = ticks_t[1:] >= m.SETTLE_S        # the first second is left out
    err = np.abs(dts[:-1] / 0.001 - 1)[keep] * 100
    s = m.summary()
    assert s["periods"] == keep.sum()
    assert abs(s["p50_percent"] - np.percentile(err, 50)) <= 0.051
    assert abs(s["p99_percent"] - np.percentile(err, 99)) <= 0.051
    assert s["max_percent"] == pytest.approx(err.max())
    # missed = periods of the clock minus ticks; at least the two of each late tick
    assert s["missed"] == round(np.sum(dts[:-1][keep] / 0.001) - keep.sum())
    assert s["missed"] >= 2 * (dts[:-1][keep] >= 0.0025).sum()
    assert len(m.hist) == len(m.EDGES) < 20000      # fixed size, whatever the run's length


def test_periods_due_after_the_last_tick_are_missed_at_stop(monkeypatch):
    """A starved executor runs no tick in the run's last 0.8 s: stop() counts those periods, once."""
    import piezo_control.ros.nodes.base as base
    clock = [0.0]
    monkeypatch.setattr(base.time, "perf_counter", lambda: clock[0])
    m = base.MissedPeriodCounter(0.001)
    for _ in range(2000):                   # 2 s on time
        m.tick()
        clock[0] += 0.001
    clock[0] += 0.8 - 0.0005                # ticks were due at 2.000 .. 2.799 s; none ran until the stop at 2.7995 s
    assert m.missed == 0
    m.stop()
    assert m.ticks + m.missed == 2800 and m.summary()["missed"] == 800
    clock[0] += 5.0                         # a second stop (the node's shutdown, later) counts nothing more
    m.stop()
    assert m.missed == 800
    on_time = base.MissedPeriodCounter(0.001)
    for _ in range(3):
        on_time.tick()
        clock[0] += 0.001
    clock[0] -= 0.0005                      # stopped half a period after the last tick: nothing missed
    on_time.stop()
    assert on_time.missed == 0 and on_time.summary()["missed"] == 0


def test_a_newcomers_announced_writers_do_not_count_as_second_writers():
    """A running graph sees a second /piezo/u writer: a newcomer that has not started (waiting, or refused
    with an error) announced it, so it does not count; a writer nobody announced does, and so does one
    announced by a node heard too long ago."""
    two = View(pubs={"/piezo/u": [Endpoint("/feedback", True), Endpoint("/feedback", True)]})
    now = 100.0

    def peer(state, seen, writes=("/piezo/u", "/piezo/u_fb")):
        return graph.Peer(nonce=f"n{state}{seen}", roles=("feedback",), node="/feedback", endpoints="/feedback",
                          pid=1, state=state, seen_s=seen, writes=writes)

    mine = peer("running", now)
    for st in ("waiting", "ready", "error", "stopped"):
        explained = graph.newcomer_writers([mine, peer(st, now - 5.0)], now)
        assert explained == {"/piezo/u": 1, "/piezo/u_fb": 1}
        assert graph.second_writers(["/piezo/u"], two, explained) == []
    assert graph.newcomer_writers([mine, peer("done", now)], now) == {}
    stale = graph.newcomer_writers([mine, peer("waiting", now - graph.NEWCOMER_MEMORY_S - 1)], now)
    assert "2 writers" in graph.second_writers(["/piezo/u"], two, stale)[0]
    three = View(pubs={"/piezo/u": [Endpoint("/feedback", True)] * 3})
    assert "3 writers" in graph.second_writers(["/piezo/u"], three, graph.newcomer_writers([mine, peer("waiting", now)], now))[0]
