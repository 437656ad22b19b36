"""`flight-state-estimator` command line: replay, simulate, play, node."""

from __future__ import annotations

import argparse
import importlib
import sys

_COMMANDS = {
    "replay": ("flight_state_estimator.replay", "estimate offline from a bag; write a report"),
    "simulate": ("flight_state_estimator.simulate", "simulate a flight with known errors"),
    "play": ("flight_state_estimator.play", "publish a bag's input topics in real time"),
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "node":
        from .node import main as node_main

        return int(node_main(argv[1:]) or 0)
    parser = argparse.ArgumentParser(
        prog="flight-state-estimator",
        description="Joint estimation of aircraft flight state and instrument errors.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in _COMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        p.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(p)
    sub.add_parser("node", help="run the live ROS 2 node (arguments: --ros-args ...)")
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
