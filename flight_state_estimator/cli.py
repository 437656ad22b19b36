"""`flight-state-estimator` command line: replay, simulate, play, node."""

from __future__ import annotations

import argparse
import importlib
import sys

_COMMANDS = {
    "replay": ("flight_state_estimator.replay.cli",
               "estimate offline from a bag; write a report"),
    "simulate": ("flight_state_estimator.sim.cli", "simulate a flight with known errors"),
    "play": ("flight_state_estimator.ros.play", "publish a bag's input topics in real time"),
    "node": ("flight_state_estimator.ros.node", "run the live ROS 2 node (then: --ros-args ...)"),
    "import": ("flight_state_estimator.importer.cli",
               "flight-test CSV or .mat export -> bag on the input topics"),
}


def _usage() -> str:
    lines = ["usage: flight-state-estimator COMMAND [options]", "", "commands:"]
    lines += [f"  {name:9s} {text}" for name, (_, text) in _COMMANDS.items()]
    lines += ["", "flight-state-estimator COMMAND --help shows a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; only the chosen command's module is imported."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command not in _COMMANDS:
        print(f"flight-state-estimator: unknown command {command!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(_COMMANDS[command][0])
    try:
        if command == "node":
            return int(module.main(rest) or 0)
        parser = argparse.ArgumentParser(
            prog=f"flight-state-estimator {command}", description=_COMMANDS[command][1]
        )
        module.add_arguments(parser)
        args = parser.parse_args(rest)
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
