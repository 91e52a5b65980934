"""piezo-sim: the offline engine.

    piezo-sim run CONFIG.yaml [...] [node.param:=value ...] [--duration S] --out DIR

runs the same scenario as ``piezo-launch`` without ROS and writes the same topics to DIR/bag/
(stamped k / sample_rate_hz), sample for sample what the lock-step graph records.
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from piezo_control.modelfile import ModelFileError
from piezo_control.scenario import scenario_from_cli


def cmd_run(a) -> int:
    from .engine import run_scenario, write_recording
    try:
        sc = scenario_from_cli(a.items, a.duration)
        bag = Path(a.out) / "bag"
        if bag.exists() and not a.overwrite:
            raise ModelFileError(f"{bag} exists (use --overwrite or another --out)")
        rec = run_scenario(sc, progress=sys.stderr.isatty())
    except (ModelFileError, ValueError) as exc:
        print(f"piezo-sim: error: {exc}", file=sys.stderr)
        return 1
    if bag.exists():
        shutil.rmtree(bag)
    write_recording(rec, bag)
    print(f"piezo-sim: {rec.n} samples in {rec.wall_s:.2f} s ({rec.n / rec.wall_s:.0f} samples/s), bag -> {bag}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="piezo-sim", description="Offline engine for the piezo control graph")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a scenario without ROS and write a bag")
    r.add_argument("items", nargs="+", help="CONFIG.yaml files and node.param:=value overrides")
    r.add_argument("--out", required=True, help="output directory (bag in OUT/bag)")
    r.add_argument("--duration", type=float, help="simulated seconds (overrides piezo_launch.duration_s)")
    r.add_argument("--overwrite", action="store_true")
    a = ap.parse_args(argv)
    return cmd_run(a)


if __name__ == "__main__":
    raise SystemExit(main())
