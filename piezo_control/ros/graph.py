"""The graph's wiring and its start/stop protocol, without rclpy (the nodes' plumbing is in nodes/base.py).

Who writes each ``/piezo/*`` topic and which of them close the loop (in clock: sim) is one table here
(``WRITER``, ``LOOP_READERS``); the recorder reads them all.  Each node announces the topics it actually
reads and writes, and the barrier checks those (in clock: wall the trajectory reads nothing).  Every node of the graph announces itself on ``/piezo/status`` (std_msgs/String,
one JSON object; reliable, transient-local, depth 1: a late joiner sees each node's latest status, and
nothing else is durable) every ``BEAT_S`` and on every change::

    {"nonce": "4711-1a2b3c4d", "roles": ["feedback"], "node": "/feedback", "endpoints": "/feedback",
     "reads": [...topics...], "writes": [...topics...], "pid": 4711, "state": "ready",
     "peers": [...nonces...], "waiting_for": "", "sent": {...}, "k": 0}

``state``: ``waiting`` (some endpoint of the node is not matched yet; ``waiting_for`` says which),
``ready`` (every endpoint is matched with every peer that should be on the other side), ``running``
(the plant has started the loop), ``done`` (the plant reached max_samples), ``stopped`` (final: ``sent``
holds the node's final per-topic message counts, published after the recorder acknowledged them),
``error``.

Start barrier (order-independent): a node is ready when, for each topic it writes, every live peer that
announced it reads the topic has a reader on it in the graph and the writer's matched-reader count covers every
QoS-compatible reader the graph shows (stray ``ros2 topic echo`` readers included: they are matched
before the start too), and, for each topic it reads, the peer that writes it has a writer on it and
the reader has matched it.  The plant starts the loop only when the loop's roles and ``recorders``
recorders are all present and ready and every one of them reports the same set of peers (so no node
can be ready against a graph that lacks a member), for ``SETTLE_S`` without interruption.  Matching is
checked from both ends because DDS discovers the two directions separately.

Two graphs on one domain: a second live node with a loop role is a conflict.  A node that has not
started stops with an error naming it (a newcomer refuses to join a running graph); a running node
stops only when the other holder is running too (two loops that could feed each other).  A second
writer on a loop topic that persists for SECOND_WRITER_CHECKS checks stops a running node (a foreign
publisher), unless a node that has not started announced it (``newcomer_writers``: a newcomer publishes no
sample before its own plant starts, which the conflict keeps it from; it refuses and its writers go, how
long that takes on a loaded machine notwithstanding: with two suites and a benchmark on two cores the
newcomer took longer than the three checks and stopped the running graph).
"""
from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass, field

from piezo_control.core.params import TOPICS

STATUS_TOPIC = "/piezo/status"
LOOP_ROLES = ("trajectory", "feedforward", "feedback", "plant")
ROLES = LOOP_ROLES + ("recorder",)
UNIQUE_ROLES = LOOP_ROLES          # several recorders may record one graph
BEAT_S = 0.5                       # a status at least this often
EXPIRE_S = 3.0                     # a peer silent for this long is gone
SETTLE_S = 0.3                     # everyone ready for this long before sample 0
DISCOVERY_S = 2.0                  # the plant starts no earlier than this after it came up: time to hear of
                                   # another graph already on the domain (whose nodes would make it refuse)
CHECK_RUNNING_S = 2.0              # once running, how often a node looks for a second writer
SECOND_WRITER_CHECKS = 3           # ... and how many checks in a row it must be there to count
NEWCOMER_MEMORY_S = 60.0           # a node heard in a not-started state within this long explains a writer

WRITER = {
    "/piezo/reference": "trajectory",
    "/piezo/reference_lead": "feedforward", "/piezo/u_ff": "feedforward",
    "/piezo/u": "feedback", "/piezo/u_fb": "feedback", "/piezo/error": "feedback",
    "/piezo/integral_gain": "feedback", "/piezo/mode": "feedback",
    "/piezo/displacement": "plant", "/piezo/amplified_voltage": "plant",
}
assert set(WRITER) == set(TOPICS)
LOOP_READERS = {
    "/piezo/displacement": ("trajectory", "feedback"),
    "/piezo/reference": ("feedforward", "feedback"),
    "/piezo/u_ff": ("feedback",),
    "/piezo/u": ("plant",),
}
LOOP_TOPICS = tuple(LOOP_READERS)


def new_nonce() -> str:
    return f"{os.getpid()}-{secrets.token_hex(4)}"


@dataclass
class Peer:
    """The latest status of one node, and when it arrived (local monotonic time)."""
    nonce: str
    roles: tuple
    node: str
    endpoints: str
    pid: int
    state: str
    seen_s: float
    peers: tuple = ()
    waiting_for: str = ""
    sent: dict = field(default_factory=dict)
    k: int = 0
    error: str = ""
    reads: tuple = ()
    writes: tuple = ()


def parse_status(text: str, now_s: float) -> Peer | None:
    """A Peer from a status message, or None if it is not one of ours (a foreign String on the topic)."""
    try:
        d = json.loads(text)
        return Peer(nonce=str(d["nonce"]), roles=tuple(str(r) for r in d["roles"]), node=str(d["node"]),
                    endpoints=str(d.get("endpoints", d["node"])), pid=int(d.get("pid", 0)),
                    state=str(d["state"]), seen_s=now_s, peers=tuple(d.get("peers", ())),
                    waiting_for=str(d.get("waiting_for", "")),
                    sent={str(k): int(v) for k, v in dict(d.get("sent", {})).items()},
                    k=int(d.get("k", 0)), error=str(d.get("error", "")),
                    reads=tuple(str(t) for t in d.get("reads", ())),
                    writes=tuple(str(t) for t in d.get("writes", ())))
    except (ValueError, KeyError, TypeError, AttributeError):
        return None


def status_text(nonce, roles, node, endpoints, state, *, peers=(), waiting_for="", sent=None, k=0,
                error="", reads=(), writes=()) -> str:
    return json.dumps({"nonce": nonce, "roles": list(roles), "node": node, "endpoints": endpoints,
                       "reads": list(reads), "writes": list(writes), "pid": os.getpid(), "state": state, "peers": sorted(peers), "waiting_for": waiting_for,
                       "sent": dict(sent or {}), "k": int(k), "error": error}, separators=(",", ":"))


class PeerTable:
    """The statuses heard so far, by nonce."""

    def __init__(self):
        self.by_nonce: dict[str, Peer] = {}

    def update(self, peer: Peer) -> None:
        self.by_nonce[peer.nonce] = peer

    def alive(self, now_s: float) -> list[Peer]:
        """Peers that beat within EXPIRE_S and have not stopped."""
        return [p for p in self.by_nonce.values()
                if now_s - p.seen_s <= EXPIRE_S and p.state not in ("stopped", "error")]

    def with_role(self, role: str, now_s: float) -> list[Peer]:
        return [p for p in self.alive(now_s) if role in p.roles]

    def final_sent(self) -> dict[str, list[tuple[Peer, bool]]]:
        """Per topic: (peer, final?) for every peer that has announced messages sent on it."""
        out: dict[str, list] = {}
        for p in self.by_nonce.values():
            for t in p.sent:
                out.setdefault(t, []).append((p, p.state == "stopped"))
        return out


RUNNING = ("running", "done")


def conflicts(peers: list[Peer], running_only: bool = False) -> list[str]:
    """Loop roles held by more than one live node (``peers`` includes the caller): two graphs on the domain.

    ``running_only``: count only nodes whose loop has started.  A running graph is not stopped by a
    newcomer that has not started (the newcomer sees the conflict itself and refuses to start, and its
    nodes never answer another graph's samples); two running graphs stop each other."""
    out = []
    for role in UNIQUE_ROLES:
        holders = sorted({p.nonce: p for p in peers if role in p.roles
                          and (not running_only or p.state in RUNNING)}.values(), key=lambda p: p.nonce)
        if len(holders) > 1:
            out.append(f"{len(holders)} {role} nodes on this ROS domain ("
                       + ", ".join(f"{p.node} pid {p.pid}" for p in holders)
                       + "): another graph shares ROS_DOMAIN_ID")
    return out


@dataclass
class Endpoint:
    node: str            # fully qualified node name of the endpoint's node
    compatible: bool     # QoS-compatible with the endpoint on our side


def endpoint_problems(my_nonce, my_pub_topics, my_sub_topics, peers: list[Peer], view) -> list[str]:
    """What keeps this node from being ready (empty: ready).

    ``view`` answers for the node: ``subscriptions(topic)`` and ``publishers(topic)`` (lists of Endpoint
    from the graph), ``matched_readers(topic)`` (our writer's matched-reader count) and
    ``matched_writers(topic)`` (our reader's matched-writer count).
    """
    problems = []
    others = [p for p in peers if p.nonce != my_nonce]
    for t in my_pub_topics:
        subs = view.subscriptions(t)
        nodes = {e.node for e in subs}
        for p in others:
            if t in p.reads and p.endpoints not in nodes:
                problems.append(f"{t}: no reader of {p.node} discovered")
        need = sum(e.compatible for e in subs)
        got = view.matched_readers(t)
        if got < need:
            problems.append(f"{t}: {got} of {need} readers matched")
    for t in my_sub_topics:
        role = WRITER.get(t)
        if role is None:          # a topic outside the graph (a driver's extra): nothing to wait for
            continue
        writers = [p for p in others if t in p.writes]
        if not writers:
            problems.append(f"{t}: no {role} announced")
            continue
        pubs = view.publishers(t)
        nodes = {e.node for e in pubs}
        for p in writers:
            if p.endpoints not in nodes:
                problems.append(f"{t}: no writer of {p.node} discovered")
        need = max(1, sum(e.compatible for e in pubs))
        got = view.matched_writers(t)
        if got < need:
            problems.append(f"{t}: {got} of {need} writers matched")
    return problems


def newcomer_writers(peers, now_s: float) -> dict[str, int]:
    """Per topic, how many nodes that have not started announce a writer on it: heard within
    NEWCOMER_MEMORY_S in any state but running or done (waiting, ready, refused with an error, stopped).

    ``peers``: every status heard (``PeerTable.by_nonce.values()``, the expired and failed ones too)."""
    out: dict[str, int] = {}
    for p in peers:
        if p.state in RUNNING or now_s - p.seen_s > NEWCOMER_MEMORY_S:
            continue
        for t in p.writes:
            out[t] = out.get(t, 0) + 1
    return out


def second_writers(my_sub_topics, view, explained=None) -> list[str]:
    """Loop topics this node reads that have more than one writer in the graph.

    ``explained``: per topic, writers accounted for by newcomers (``newcomer_writers``) that do not count."""
    out = []
    explained = explained or {}
    for t in my_sub_topics:
        allowed = 1 + explained.get(t, 0)
        if t not in LOOP_TOPICS or view.count_publishers(t) <= allowed:    # the cheap count first
            continue
        pubs = view.publishers(t)
        if len(pubs) > allowed:
            out.append(f"{t} has {len(pubs)} writers ({', '.join(sorted(e.node for e in pubs))}): "
                       "a second graph or a foreign publisher shares ROS_DOMAIN_ID")
    return out


def barrier(me: Peer, peers: list[Peer], recorders: int) -> str:
    """Empty when the plant may start; otherwise what it waits for (one line).

    ``me`` is the plant's own (not yet published) status; ``peers`` every live status heard.
    """
    everyone = {p.nonce: p for p in peers}
    everyone[me.nonce] = me
    missing = [r for r in LOOP_ROLES if not any(r in p.roles for p in everyone.values())]
    n_rec = sum("recorder" in p.roles for p in everyone.values())
    waits = []
    if missing:
        waits.append("no " + ", ".join(missing))
    if n_rec < recorders:
        waits.append(f"{n_rec} of {recorders} recorders")
    waits += conflicts(list(everyone.values()))
    nonces = set(everyone)
    for p in everyone.values():
        if p.state == "running" and p.nonce != me.nonce:
            # running already: it belongs to a loop another plant started (its state would not fit a new run)
            waits.append(f"{p.node} is already running with another plant (restart it)")
        elif p.state != "ready":
            waits.append(f"{p.node}: {p.waiting_for or p.state}")
        elif set(p.peers) | {p.nonce} != nonces:
            waits.append(f"{p.node} has not seen every peer yet")
    return "; ".join(waits)
