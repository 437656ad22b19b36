"""``flight-state-estimator replay BAG --out DIR [...]``: the replay's command line.

:func:`add_arguments` and :func:`run` (used by flight_state_estimator.cli), and
:func:`main` (``python -m flight_state_estimator.replay.cli``): parameters from
--params-file and -p, the replay (:func:`.pipeline.replay_bag`), errors on one line
(exit 2 on bad input, 1 on a failure to write), the summary line.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ..params.files import resolve
from ..params.schema import ParameterError
from ..text import one_line
from .errors import ReplayError
from .outdir import Terminated, terminate_cleanly
from .pipeline import replay_bag
from .summary import summary_line

PROG = "flight-state-estimator replay"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``flight-state-estimator replay``."""
    parser.add_argument("bag", metavar="BAG", nargs="+",
                        help="rosbag2 folder (sqlite3 or mcap); several: several maneuvers of "
                        "one aircraft, analysed together (one set of instrument errors, each "
                        "maneuver its own start)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--params-file", metavar="YAML",
                        help="ROS parameter file (the node's; flight_state_estimator: "
                        "{ros__parameters: {...}})")
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="set a parameter (repeatable; after --params-file)")
    parser.add_argument("--filter", metavar="NAME", help="ekf, joint_ud or joint "
                        "(default: the parameter 'filter', ekf)")
    parser.add_argument("--method", default="filter", metavar="NAME",
                        help="filter (the recursive filter, default: causal estimates), "
                        "smoother (the filter pass, then the fixed-interval Rauch-Tung-Striebel "
                        "smoother: every row the best estimate from the whole record; "
                        "docs/guide/replay.md) or oem (the filter pass, then the batch "
                        "output-error fit of the whole record; docs/guide/oem.md)")
    parser.add_argument("--remap", action="append", default=[], metavar="FROM:=TO",
                        help="read an input topic from another bag topic, as ROS remapping: "
                        "imu/data:=/my/imu (repeatable)")
    parser.add_argument("--truth", metavar="JSON",
                        help="truth.json to compare with (default: BAG/truth.json if present)")
    parser.add_argument("--force", action="store_true",
                        help="replace DIR if it exists (only a previous replay output)")
    parser.add_argument("--no-report", action="store_true", help="skip report.html and plots")
    parser.add_argument("--no-bag", action="store_true", help="skip the output bag")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")


def run(args: argparse.Namespace) -> int:
    """Run the replay from parsed options: 0 on success, 2 on bad input, 1 on failure,
    128 + the signal's number after SIGTERM or SIGHUP (nothing written, nothing left)."""
    try:
        try:
            params = resolve(args.params_file, args.param)
        except ParameterError as err:
            raise ReplayError(f"parameter {err}") from None
        progress = (not args.quiet) and sys.stderr.isatty()
        with terminate_cleanly():
            summary = replay_bag(
                args.bag, args.out, params, filter_name=args.filter, remap=args.remap,
                truth=args.truth, progress=progress, force=args.force,
                report=not args.no_report, write_bag=not args.no_bag, method=args.method,
            )
    except Terminated as sig:
        print(f"{PROG}: terminated by {sig}: nothing written to {args.out}", file=sys.stderr)
        return 128 + sig.signum
    except ReplayError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"{PROG}: error: {one_line(err)}", file=sys.stderr)
        return 1
    for text in summary.get("warnings", []):
        print(f"{PROG}: warning: {text}", file=sys.stderr)
    verdict = summary.get("verdict", {})
    if verdict.get("status") == "failed":  # the run went through; its answer did not
        print(f"{PROG}: warning: verdict failed: {verdict['reasons'][0]} (do not use these "
              f"numbers; every reason in {args.out}/summary.json)", file=sys.stderr)
    if "report_error" in summary:
        print(f"{PROG}: warning: no report ({summary['report_error']}); the estimates are in "
              f"{args.out}", file=sys.stderr)
    if not args.quiet:
        print(summary_line(summary, args.out))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m flight_state_estimator.replay.cli BAG --out DIR [...]``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Estimate flight state and instrument errors offline from a bag; write "
        "estimates.csv, summary.json, report.html and an output bag into DIR.",
    )
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
