"""Scenario configuration: ROS parameter files (``node: ros__parameters:``), overrides, run schedule.

One scenario file drives both the ROS graph (``piezo-launch``) and the offline engine (``piezo-sim run``):

```yaml
/**:
  ros__parameters: {clock: sim, sample_rate_hz: 25000.0}     # applies to every node
trajectory:
  ros__parameters: {shape: sine, frequency: 100.0}
feedback:
  ros__parameters: {mode: FF}
piezo_launch:                                              # the launcher's own node: how to run
  ros__parameters:
    duration_s: 0.4
    schedule: ["0.1 feedback.mode:=FB", "0.2 feedback.mode:=FF+PID"]   # run-time parameter changes
```
Everything is checked against piezo_control.core.params before anything starts: an unknown node,
parameter or value is one clear error line.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import yaml

from piezo_control.core.modelfile import ModelFileError, load_yaml
from piezo_control.core.cores import LIMIT_PARAMS, check_graph, model_limit_defaults
from piezo_control.core.params import NODE_PARAMS, spec_map

GRAPH_NODES = ("trajectory", "feedforward", "feedback", "plant", "recorder")
LAUNCHER = "piezo_launch"
LAUNCHER_PARAMS = {"duration_s": 0.2, "schedule": []}


class ConfigError(ModelFileError):
    pass


@dataclass
class ScheduledChange:
    at_s: float
    node: str
    param: str
    value: object

    def sample(self, fs: float) -> int:
        return int(round(self.at_s * fs))


@dataclass
class Scenario:
    params: dict                 # node -> {param: value}, complete (defaults filled in)
    duration_s: float = 0.2
    schedule: list = field(default_factory=list)
    sources: list = field(default_factory=list)

    @property
    def fs(self) -> float:
        return float(self.params["plant"]["sample_rate_hz"])

    @property
    def n_samples(self) -> int:
        return int(round(self.duration_s * self.fs))


def parse_override(text: str) -> tuple[str, str, object]:
    """'node.param:=value' -> (node, param, value); the value is read as YAML (1.5, true, FF)."""
    if ":=" not in text or "." not in text.split(":=", 1)[0]:
        raise ConfigError(f"override '{text}': expected node.param:=value")
    key, raw = text.split(":=", 1)
    node, param = key.split(".", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    if node == "feedback" and param == "mode":   # FF+PID reads as a string anyway; keep it so
        value = str(raw)
    return node, param, value


def _check(node: str, param: str, value, where: str):
    if node == LAUNCHER:
        if param not in LAUNCHER_PARAMS:
            raise ConfigError(f"{where}: {LAUNCHER} has no parameter '{param}' (known: duration_s, schedule)")
        return value
    if node not in NODE_PARAMS:
        raise ConfigError(f"{where}: unknown node '{node}' (known: {', '.join(GRAPH_NODES)}, {LAUNCHER})")
    specs = spec_map(node)
    if param not in specs:
        raise ConfigError(f"{where}: node '{node}' has no parameter '{param}'")
    try:
        return specs[param].check(value)
    except ValueError as exc:
        raise ConfigError(f"{where}: {node}: {exc}") from None


def scenario_from_cli(items, duration_s=None) -> Scenario:
    """Command-line items (YAML files and node.param:=value overrides) and --duration."""
    files = [x for x in items if ":=" not in x]
    overrides = [x for x in items if ":=" in x]
    if duration_s is not None:
        overrides.append(f"{LAUNCHER}.duration_s:={duration_s}")
    return load_scenario(files, overrides)


def _model_limit_defaults(fb: dict, given: set) -> None:
    """The feedback's voltage-limit parameters not set by the user default to the model file's limits, as
    the feedback node declares them (``FeedbackNode.default_for``); a model that does not load is left to
    ``make_feedback`` to report."""
    todo = [k for k in LIMIT_PARAMS if k not in given]
    if not todo:
        return
    try:
        defaults = model_limit_defaults(fb["model"])
    except (ModelFileError, ValueError, OSError):
        return
    for k in todo:
        fb[k] = defaults[k]


def load_scenario(paths=(), overrides=()) -> Scenario:
    params = {n: {p.name: p.default for p in NODE_PARAMS[n]} for n in GRAPH_NODES}
    given = {n: set() for n in GRAPH_NODES}       # the parameters a file or an override set
    launcher = dict(LAUNCHER_PARAMS)
    sources = []
    for path in paths:
        try:
            data = load_yaml(path)
        except UnicodeDecodeError:
            raise ConfigError(f"{path}: not a text file (expected a YAML parameter file)") from None
        sources.append(str(path))
        wildcard = {}
        for key, body in data.items():
            if not isinstance(key, str):
                raise ConfigError(f"{path}: top-level key {key!r} is not a node name (expected node: ros__parameters: ...)")
            if not isinstance(body, dict) or "ros__parameters" not in body:
                raise ConfigError(f"{path}: '{key}' has no ros__parameters (expected node: ros__parameters: ...)")
            rp = body["ros__parameters"] or {}
            if not isinstance(rp, dict):
                raise ConfigError(f"{path}: {key}.ros__parameters must be a mapping")
            name = key.lstrip("/")
            if name in ("**", "*"):
                wildcard.update(rp)
                continue
            for p, v in rp.items():
                if name == LAUNCHER:
                    launcher[p] = _check(name, p, v, str(path))
                else:
                    params.setdefault(name, {})
                    params[name][p] = _check(name, p, v, str(path))
                    given.setdefault(name, set()).add(p)
        for p, v in wildcard.items():
            hit = False
            for n in GRAPH_NODES:
                if p in spec_map(n):
                    params[n][p] = _check(n, p, v, f"{path} (/**)")
                    given[n].add(p)
                    hit = True
            if not hit:
                raise ConfigError(f"{path}: /** parameter '{p}' is not a parameter of any node")
    for text in overrides:
        node, p, v = parse_override(text)
        if node == "*" or node == "**":
            for n in GRAPH_NODES:
                if p in spec_map(n):
                    params[n][p] = _check(n, p, v, f"override {text}")
                    given[n].add(p)
            continue
        if node == LAUNCHER:
            launcher[p] = _check(node, p, v, f"override {text}")
        else:
            params[node][p] = _check(node, p, v, f"override {text}")
            given.setdefault(node, set()).add(p)
    _model_limit_defaults(params["feedback"], given["feedback"])
    for node in ("trajectory", "recorder"):     # the stage's reach and the bag's units: the nominal model's
        if "model" not in given[node]:
            params[node]["model"] = params["feedforward"]["model"]
    # shared settings must agree across the graph
    for key in ("sample_rate_hz", "clock", "wall_rate_hz"):
        vals = {params[n][key] for n in GRAPH_NODES}
        if len(vals) > 1:
            raise ConfigError(f"{key} differs between nodes ({sorted(map(str, vals))}); set it under /**")
    dur = launcher["duration_s"]
    if isinstance(dur, bool) or not isinstance(dur, (int, float)) or not math.isfinite(dur) or dur <= 0:
        raise ConfigError(f"{LAUNCHER}.duration_s must be a positive number of seconds")
    schedule = []
    if not isinstance(launcher.get("schedule") or [], list):
        raise ConfigError(f"{LAUNCHER}.schedule must be a list of 'SECONDS node.param:=value' entries")
    for item in launcher.get("schedule") or []:
        if item == "":          # [""]: how a parameter file (DIR/params.yaml) spells an empty schedule
            continue
        if not isinstance(item, str) or " " not in item.strip():
            raise ConfigError(f"schedule entry '{item}': expected 'SECONDS node.param:=value'")
        t, ov = item.strip().split(None, 1)
        try:
            at = float(t)
        except ValueError:
            at = float("nan")
        if not (math.isfinite(at) and at >= 0):
            raise ConfigError(f"schedule entry '{item}': '{t}' is not a time in seconds >= 0")
        node, p, v = parse_override(ov)
        schedule.append(ScheduledChange(at, node, p, _check(node, p, v, f"schedule {item}")))
    schedule.sort(key=lambda c: c.at_s)
    # the law: mode, controller and combine agree, and the two nodes' laws fit together
    try:
        check_graph(params)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    # the feed-forward follows the trajectory it compensates
    params["feedforward"]["trajectory_shape"] = params["trajectory"]["shape"]
    params["feedforward"]["trajectory_frequency"] = params["trajectory"]["frequency"]
    return Scenario(params, float(dur), schedule, sources)
