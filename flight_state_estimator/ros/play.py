"""`flight-state-estimator play BAG`: publish a bag's input topics with their recorded timing.

A small stand-in for ``ros2 bag play``: messages are published as the raw CDR
bytes stored in the bag (``Publisher.publish(bytes)``, no deserialization), at
the times of their bag (receive) timestamps scaled by ``--rate``, optionally
with ``/clock`` (rosgraph_msgs/Clock) so that a node with ``use_sim_time``
follows the bag's time. ``--loop`` starts again at the end (the stamps jump
back: the node resets or holds, as its ``time_jump_policy`` says).

Publishers are reliable, KEEP_LAST with a deep queue (compatible with the
node's best-effort subscriptions). Before the first message the player waits
(``--wait``) until every topic has a subscriber, then SETTLE_S more (the subscriber's
side of the match can lag the publisher's, and a best-effort reader drops what comes
before it), so that nothing is lost to discovery, and at the end until the reliable
subscribers have acknowledged every message (at most ACK_TIMEOUT_S).
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from ..text import one_line
from . import bagio

PUBLISH_QOS_DEPTH = 1000
ACK_TIMEOUT_S = 5.0
"""At the end, wait up to this long for reliable subscribers to acknowledge every message."""
SETTLE_S = 0.5
"""After every topic has a subscriber, wait this long before the first message."""
CLOCK_RATE_HZ = 100.0
"""Rate of /clock messages in bag time (ros2 bag play's default is 40 Hz)."""

_SPIN_AHEAD_S = 0.0015  # busy-wait the last part of a sleep for accurate timing


class PlayError(RuntimeError):
    """A bag cannot be played; the message is one line."""


def _positive_or_zero(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v) or v < 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `flight-state-estimator play`."""
    parser.add_argument("bag", help="rosbag2 folder (sqlite3 or mcap)")
    parser.add_argument("--rate", type=_positive_or_zero, default=1.0,
                        help="speed factor on the recorded timing (default 1 = real time; "
                        "0 = as fast as possible, which a best-effort subscriber may not "
                        "keep up with)")
    parser.add_argument("--fast", action="store_true", help="same as --rate 0")
    parser.add_argument("--clock", action="store_true",
                        help=f"also publish /clock (rosgraph_msgs/Clock) at {CLOCK_RATE_HZ:g} Hz "
                        "of bag time, for nodes with use_sim_time:=true")
    parser.add_argument("--loop", action="store_true", help="play again from the start, forever")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC",
                        help="topics to play (default: the contract's input topics found in "
                        "the bag; 'all' = every topic)")
    parser.add_argument("--remap", action="append", default=[], metavar="FROM:=TO",
                        help="publish bag topic FROM on topic TO (repeatable)")
    parser.add_argument("--wait", type=_positive_or_zero, default=3.0, metavar="S",
                        help="wait up to S seconds for a subscriber on every topic before "
                        "starting (default 3)")
    parser.add_argument("--start-offset", type=_positive_or_zero, default=0.0, metavar="S",
                        help="skip the first S seconds of the bag")
    parser.add_argument("--quiet", action="store_true", help="no summary line")


def _message_class(msgtype: str) -> Any:
    """rclpy message class of ``pkg/msg/Name``."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise PlayError(f"unsupported message type name {msgtype!r}")
    pkg, sub, name = parts
    try:
        return getattr(importlib.import_module(f"{pkg}.{sub}"), name)
    except (ImportError, AttributeError):
        raise PlayError(f"message type {msgtype} is not available in this ROS "
                        "installation") from None


def _parse_remaps(rules: Iterable[str]) -> dict[str, str]:
    out = {}
    for rule in rules:
        if ":=" not in rule:
            raise PlayError(f"malformed remap {rule!r}, expected FROM:=TO")
        a, b = rule.split(":=", 1)
        if not a.strip() or not b.strip():
            raise PlayError(f"malformed remap {rule!r}, expected FROM:=TO")
        out[bagio.normalize_topic(a)] = bagio.normalize_topic(b)
    return out


def plan(bag: str | Path, topics: Sequence[str] | None) -> dict[str, str]:
    """Topics to play: {bag topic: msgtype}. Raises PlayError."""
    try:
        info = bagio.bag_info(bag)
    except bagio.BagError as err:
        raise PlayError(str(err)) from None
    have = info["topics"]
    if not have:
        raise PlayError(f"bag {bag} has no messages")
    if topics is None:
        chosen = [t for t in have if bagio.topic_kind(t) is not None]
        if not chosen:
            raise PlayError(
                f"bag {bag} has none of the input topics "
                f"({', '.join(bagio.BAG_TOPICS.values())}); it has {', '.join(have)}; "
                "choose with --topics (and --remap)"
            )
    elif list(topics) == ["all"]:
        chosen = list(have)
    else:
        norm = {bagio.normalize_topic(t): t for t in have}
        chosen = []
        for t in topics:
            n = bagio.normalize_topic(t)
            if n not in norm:
                raise PlayError(f"topic {t} is not in bag {bag} (it has {', '.join(have)})")
            chosen.append(norm[n])
    return {t: have[t]["type"] for t in chosen}


class Player:
    """Publishes the messages of one bag; used by run() and by tests."""

    def __init__(self, node: Any, bag: str | Path, topics: dict[str, str],
                 remap: dict[str, str], rate: float, clock: bool) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.node = node
        self.bag = Path(bag)
        self.topics = topics
        self.rate = rate
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISH_QOS_DEPTH,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.pubs = {}
        for t, typ in topics.items():
            out = remap.get(bagio.normalize_topic(t), t)
            self.pubs[t] = node.create_publisher(_message_class(typ), out, qos)
        self.clock_pub = None
        if clock:
            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(
                Clock, "/clock", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.published = dict.fromkeys(topics, 0)
        self.late_max_s = 0.0

    def wait_for_subscribers(self, timeout: float) -> bool:
        """True when every topic has a subscriber (or after timeout: False)."""
        end = time.monotonic() + timeout
        while True:
            if all(p.get_subscription_count() > 0 for p in self.pubs.values()):
                time.sleep(SETTLE_S)  # the readers' side of the match
                return True
            if time.monotonic() >= end:
                return False
            time.sleep(0.02)

    def wait_for_acks(self, timeout: float) -> bool:
        """Wait until every reliable subscriber has acknowledged everything published
        (at most `timeout` s in all); best-effort subscribers (the node) do not count."""
        from rclpy.duration import Duration

        end = time.monotonic() + timeout
        ok = True
        for p in self.pubs.values():
            left = max(end - time.monotonic(), 0.0)
            ok = p.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        return ok

    def _publish_clock(self, t_ns: int) -> None:
        from rosgraph_msgs.msg import Clock

        assert self.clock_pub is not None
        m = Clock()
        m.clock.sec, m.clock.nanosec = bagio.split_stamp(t_ns)
        self.clock_pub.publish(m)

    def play_once(self, start_offset_s: float = 0.0, should_stop: Any = None) -> int:
        """Publish every message once with its timing; returns the number published."""
        it = bagio.iter_messages(self.bag, topics=list(self.topics), raw=True)
        t0_bag: int | None = None
        t0_wall = 0.0
        next_clock = -1
        clock_step = int(1e9 / CLOCK_RATE_HZ)
        n = 0
        try:
            for topic, _typ, ts, data in it:
                if t0_bag is None:
                    t0_bag = ts + int(start_offset_s * 1e9)
                    t0_wall = time.monotonic()
                if ts < t0_bag:
                    continue
                if self.rate > 0.0:
                    due = t0_wall + (ts - t0_bag) * 1e-9 / self.rate
                    delay = due - time.monotonic()
                    if delay > _SPIN_AHEAD_S:
                        time.sleep(delay - _SPIN_AHEAD_S)
                    while time.monotonic() < due:
                        pass
                    self.late_max_s = max(self.late_max_s, time.monotonic() - due)
                if self.clock_pub is not None and ts >= next_clock:
                    self._publish_clock(ts)
                    next_clock = ts + clock_step
                self.pubs[topic].publish(bytes(data))
                self.published[topic] += 1
                n += 1
                if should_stop is not None and should_stop():
                    break
        except bagio.BagError as err:
            raise PlayError(str(err)) from None
        finally:
            it.close()
        return n


def run(args: argparse.Namespace) -> int:
    """`flight-state-estimator play`; returns the exit code."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rate = 0.0 if args.fast else float(args.rate)
    try:
        topics = plan(args.bag, args.topics)
        remap = _parse_remaps(args.remap)
        for typ in topics.values():
            _message_class(typ)
    except PlayError as err:
        print(f"flight-state-estimator play: error: {err}", file=sys.stderr)
        return 1
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=["flight_state_estimator_play"])
    node = None
    rc = 0
    try:
        node = rclpy.create_node("flight_state_estimator_play")
        player = Player(node, args.bag, topics, remap, rate, args.clock)
        if args.wait > 0 and not player.wait_for_subscribers(args.wait):
            missing = [t for t, p in player.pubs.items() if p.get_subscription_count() == 0]
            node.get_logger().warning(f"no subscriber yet on {', '.join(missing)}; playing anyway")
        wall0 = time.monotonic()
        total = 0
        loops = 0
        while True:
            total += player.play_once(args.start_offset, should_stop=lambda: not rclpy.ok())
            loops += 1
            if not args.loop or not rclpy.ok():
                break
        # let the last messages leave before the publishers go away: reliable
        # subscribers acknowledge them (repairs can take a while on a loaded machine)
        player.wait_for_acks(ACK_TIMEOUT_S)
        time.sleep(0.2)
        if not args.quiet:
            dt = time.monotonic() - wall0
            counts = ", ".join(f"{t} {n}" for t, n in player.published.items())
            print(f"played {total} messages in {dt:.2f} s ({loops} pass(es)): {counts}; "
                  f"latest {player.late_max_s * 1e3:.1f} ms behind schedule", file=sys.stderr)
    except PlayError as err:
        print(f"flight-state-estimator play: error: {err}", file=sys.stderr)
        rc = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 0
    except Exception as err:  # e.g. publishing while SIGTERM shuts the context down
        if rclpy.ok():
            print(f"flight-state-estimator play: error: {one_line(err)}", file=sys.stderr)
            rc = 1
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:
                pass
        rclpy.try_shutdown()
    return rc


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m flight_state_estimator.play BAG ...``."""
    ap = argparse.ArgumentParser(prog="flight-state-estimator play",
                                 description="Publish a bag's input topics with their timing.")
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
