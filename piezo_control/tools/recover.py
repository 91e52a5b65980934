"""piezo-recover: a bag from what a killed recorder left behind.

    piezo-recover BAG.partial [--out BAGDIR] [--overwrite]

A recorder that is killed outright (SIGKILL, OOM killer, power cut with the data already written)
leaves ``BAG.partial/BAG_0.mcap`` without its summary and footer, often cut inside a record.
piezo-recover keeps every complete, valid chunk up to the first damaged record, byte for byte,
and writes a complete bag (default: BAG, i.e. the input without ``.partial``), then prints one line
per topic and where the damage began.  The input is left as it is.

Exit 0 when something was recovered.  Bad input (no such path, not an MCAP file, nothing
recoverable, output directory exists and is not empty without --overwrite): one line
``piezo-recover: error: ...`` on stderr, exit 1, nothing written.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from piezo_control.tools.bag import BagError, default_recovery_dir, describe_damage, recover_bag


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, like every other error of this command
        raise BagError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="piezo-recover", description=__doc__.split("\n\n")[2].strip())
    p.add_argument("bag", metavar="BAG.partial",
                   help="the partial bag directory (or an .mcap file) a writer left behind")
    p.add_argument("--out", metavar="BAGDIR",
                   help="where to write the recovered bag (default: BAG without .partial; "
                        "any other input X gives X.recovered)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing non-empty output directory")
    return p


def _seconds(ns: int) -> str:
    return f"{ns / 1e9:.3f} s"


def main(argv=None) -> int:
    try:
        args = _parser().parse_args(argv)
        src = Path(args.bag).expanduser()
        out = Path(args.out).expanduser() if args.out else default_recovery_dir(src)
        start = time.perf_counter()
        report = recover_bag(src, out, overwrite=args.overwrite)
        elapsed = time.perf_counter() - start
    except BagError as exc:
        print(f"piezo-recover: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    width = max(len(t) for t in report["topics"])
    for topic, entry in report["topics"].items():
        print(f"{topic:<{width}}  {entry['count']:>10} messages  {entry['type']}")
    if report["damage"] is None:
        print(f"no damage: the data section is complete ({report['chunks']} chunks); "
              "only the summary and footer were rebuilt")
    else:
        print(describe_damage(report["damage"], report["file_size"]))
    span = (_seconds(report["end_ns"] - report["start_ns"])
            if report["start_ns"] is not None else "0 s")
    print(f"wrote {report['output']}: {report['messages']} messages in {report['chunks']} chunks, "
          f"{span} of data ({elapsed:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
