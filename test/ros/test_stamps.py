"""Output stamps equal input stamps exactly (domain: ROS_DOMAIN_ID, else 73).

Float seconds cannot hold a stamp like sec=1_700_000_000, nanosec=123_456_789 (float64
resolution at 1.7e9 s is 0.24 us): built back from seconds, an output stamp came out up to
0.12 us off. The integer nanoseconds of each input message now travel with its stamp
(stamps.Stamp) through the Sequencer and the estimator to the Estimate, and every output
stamp is built from them: checked here for the Sequencer/estimator, the offline replay's
output bag and the live rclpy node.
"""

from __future__ import annotations

import math
import pickle
import signal
import struct

import numpy as np
import pytest
from node_harness import Driver, NodeProcess, module_domain, no_traceback, sim_events
from replay_util import read_arrays, simulate_bag, write_arrays

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.sequencer import Sample, Sequencer
from flight_state_estimator.core.stamps import Stamp, from_sec_nsec, make_stamps, stamp_ns
from flight_state_estimator.params.files import resolve
from flight_state_estimator.replay import pipeline as replay
from flight_state_estimator.ros import bagio, convert
from flight_state_estimator.ros import messages as rosmsgs

DOMAIN = module_domain(73)
SEC = 1_700_000_000
NSEC = 123_456_789
OFFSET_NS = NSEC
"""Added to the simulator's stamps (whole 5 ms steps from 1_700_000_000 s): the first IMU
stamp becomes sec=1_700_000_000, nanosec=123_456_789."""


def _jitter(k: np.ndarray) -> np.ndarray:
    """-1, 0, +1 ns by turns: the neighbours of each stamp too."""
    return (np.asarray(k) % 3) - 1


def _float_route(ns: int) -> int:
    """What the stamp became through float seconds (the old way)."""
    sec, nsec = divmod(ns, 10**9)
    return stamp_ns(float(sec + nsec * 1e-9))


def test_float_seconds_cannot_hold_these_stamps():
    """The stamps below really are ones the float route changed (so the tests can fail)."""
    stamps = [SEC * 10**9 + NSEC + d for d in (-1, 0, 1)]
    assert all(_float_route(ns) != ns for ns in stamps)
    assert max(abs(_float_route(ns) - ns) for ns in range(stamps[0], stamps[0] + 1000)) > 100


def test_stamp_is_the_float_with_exact_ns():
    s = from_sec_nsec(SEC, NSEC)
    assert s.ns == SEC * 10**9 + NSEC and stamp_ns(s) == s.ns
    assert float(s) == SEC + NSEC * 1e-9 == convert.stamp_seconds(
        type("H", (), {"stamp": type("T", (), {"sec": SEC, "nanosec": NSEC})})())
    assert Stamp(s.ns) == s and Stamp(s.ns).ns == s.ns
    assert repr(s) == repr(float(s)) and f"{s:.6f}" == f"{float(s):.6f}"
    assert type(s + 0.0) is float and type(s - s) is float  # arithmetic: plain floats
    assert pickle.loads(pickle.dumps(s)).ns == s.ns
    assert [x.ns for x in make_stamps([float(s)], [s.ns])] == [s.ns]
    # a plain float is rounded to the nearest ns, as before
    assert stamp_ns(3.0000000004) == 3 * 10**9 and stamp_ns(2.9999999996) == 3 * 10**9
    with pytest.raises(ValueError):
        stamp_ns(math.nan)
    t = rosmsgs.stamp_from_seconds(s)
    assert (t.sec, t.nanosec) == (SEC, NSEC)


def _samples(n_imu: int = 400) -> list[Sample]:
    """A level flight: IMU at 200 Hz with stamps around sec.123456789 +-1 ns, air data,
    attitude and altitude at 50 Hz on the same stamps (as Stamps, made as convert does)."""
    out = []
    base = SEC * 10**9 + NSEC
    for k in range(n_imu):
        ns = base + k * 5_000_000
        if k % 4 == 0:
            st = from_sec_nsec(*divmod(ns, 10**9))
            out += [Sample("air_data", st, (60.0, 0.05, 0.0)),
                    Sample("altitude", st, (1000.0,)),
                    Sample("attitude", st, (0.05, 0.0, 0.3))]
        st = from_sec_nsec(*divmod(ns + int(_jitter(k)), 10**9))
        out.append(Sample("imu", st, (0.49, 0.0, -9.79, 0.0, 0.0, 0.0)))
    return out


def test_estimates_carry_the_imu_stamps_through_the_sequencer():
    p = resolve(None, {})
    got: list[int] = []
    seq = Sequencer(FlightEstimator(p), p["reorder_window"],
                    on_estimate=lambda e: got.append(e.stamp_ns))
    samples = _samples()
    imu = [s for s in samples if s.kind == "imu"]
    dup = [s for s in samples if s.kind == "air_data"][62]  # stamped at IMU sample 248
    late = from_sec_nsec(*divmod(imu[248].stamp.ns + 2_500_007, 10**9))
    for s in samples:
        seq.push(s)
        if s is imu[250]:  # 10 ms later: within the reorder window
            seq.push(dup._replace(values=(61.0, 0.05, 0.0)))  # same stamp again: dropped
            seq.push(Sample("altitude", late, (1000.5,)))  # late: re-sequenced
    assert seq.stats.reordered == 1 and seq.stats.rejected["air_data"] == {"duplicate": 1}
    want = [s.stamp.ns for s in imu]
    assert got == want[-len(got):] and len(got) > 300
    assert sum(_float_route(ns) != ns for ns in got) > 0.9 * len(got)


def test_estimate_time_from_a_measurement_is_exact_too():
    """Started by a measurement stamped after the IMU sample: the estimate's time is that
    measurement's stamp, exactly."""
    p = resolve(None, {})
    est = FlightEstimator(p)
    got = []
    seq = Sequencer(est, p["reorder_window"], on_estimate=lambda e: got.append(e.stamp_ns))
    t_meas = from_sec_nsec(SEC, NSEC + 3_000_001)
    for s in (Sample("air_data", t_meas, (60.0, 0.05, 0.0)),
              Sample("altitude", t_meas, (1000.0,)), Sample("attitude", t_meas, (0.05, 0.0, 0.3)),
              Sample("imu", from_sec_nsec(SEC, NSEC), (0.49, 0.0, -9.79, 0.0, 0.0, 0.0))):
        seq.push(s)
    assert got == [t_meas.ns]


def test_no_repeated_stamp_after_an_initialization_ahead_of_the_imu():
    """Measurements stamped after the IMU sample that initializes the estimator (DDS
    delivers topics in any order): the first estimate is at the measurements' time; the
    IMU samples still behind it give no estimate, rather than that one again (a CI
    failure: a state at a measurement stamp, repeated)."""
    p = resolve(None, {})
    got = []
    seq = Sequencer(FlightEstimator(p), p["reorder_window"],
                    on_estimate=lambda e: got.append(e.stamp_ns))
    base = SEC * 10**9 + NSEC
    t_meas = from_sec_nsec(*divmod(base + 12 * 5_000_000, 10**9))
    imu_ns = [base + k * 5_000_000 + int(_jitter(k)) for k in range(10, 15)]
    for kind, v in (("air_data", (60.0, 0.05, 0.0)), ("altitude", (1000.0,)),
                    ("attitude", (0.05, 0.0, 0.3))):
        seq.push(Sample(kind, t_meas, v))
    for ns in imu_ns:
        seq.push(Sample("imu", from_sec_nsec(*divmod(ns, 10**9)),
                        (0.49, 0.0, -9.79, 0.0, 0.0, 0.0)))
    # IMU 10 initializes at the measurements' time; 11 is behind that estimate; 12 is
    # 1 ns before it (the same time in float seconds): its estimate is not reported, as
    # the reported stamps only increase (test_sequencer_report.py)
    assert imu_ns[2] == t_meas.ns - 1
    assert got == [t_meas.ns, *imu_ns[3:]]
    assert seq.estimator.counters.skipped["imu_behind_estimate"] == 1
    assert seq.stats.unreported == 1


def _restamp(arrays: dict, offset: int = OFFSET_NS) -> dict:
    for kind, d in arrays.items():
        d["stamp_ns"] = d["stamp_ns"] + offset
        d["bag_ns"] = d["bag_ns"] + offset
        if kind == "imu":
            d["stamp_ns"] = d["stamp_ns"] + _jitter(np.arange(d["stamp_ns"].size))
    return arrays


@pytest.fixture(scope="module")
def odd_bag(tmp_path_factory):
    base = tmp_path_factory.mktemp("odd")
    src = simulate_bag(base / "sim", duration=6.0)
    arrays = _restamp(read_arrays(src))
    assert int(arrays["imu"]["stamp_ns"][0]) == SEC * 10**9 + NSEC - 1
    return write_arrays(base / "odd", arrays), arrays["imu"]["stamp_ns"]


@pytest.mark.parametrize("rate", [0.0, 50.0])
def test_replay_output_stamps_are_the_input_stamps(odd_bag, tmp_path, rate):
    bag, imu_ns = odd_bag
    seen: list[int] = []
    s = replay.replay_bag(bag, tmp_path / "o", {"publish_rate": rate}, report=False,
                          on_estimate=lambda e: seen.append(e.stamp_ns))
    imu = set(imu_ns.tolist())
    assert seen and set(seen) <= imu and seen == sorted(seen)
    by_topic: dict[str, list[int]] = {}
    for topic, _typ, ts, data in bagio.iter_messages(tmp_path / "o" / "estimates", raw=True):
        sec, nsec = struct.unpack_from("<iI", data, 4)
        ns = sec * 10**9 + nsec
        assert ns == ts  # bag time = header stamp
        by_topic.setdefault(topic, []).append(ns)
    assert sorted(by_topic) == ["/air_velocity", "/imu/corrected", "/instrument_errors",
                                "/state"]
    stamps = by_topic["/state"]
    assert by_topic["/imu/corrected"] == by_topic["/instrument_errors"] == stamps
    assert by_topic["/air_velocity"] == stamps
    assert len(stamps) == s["output_bag"]["messages_per_topic"] > 0
    assert set(stamps) <= imu  # every output stamp is an input IMU stamp, to the ns
    if rate == 0.0:
        assert stamps == seen  # one per estimate, each with its IMU message's stamp
    assert sum(_float_route(ns) != ns for ns in stamps) > 0.9 * len(stamps)
    # the CSV keeps t in seconds (%.6f), as documented
    first_row = (tmp_path / "o" / "estimates.csv").read_text().splitlines()[1]
    assert first_row.split(",")[0] == f"{seen[0] * 1e-9:.6f}"


# ------------------------------------------------------------------------ the live node
def _restamp_event(kind: str, data: bytes, k: int) -> tuple[int, bytes]:
    sec, nsec = struct.unpack_from("<iI", data, 4)
    ns = sec * 10**9 + nsec + OFFSET_NS + (int(_jitter(k)) if kind == "imu" else 0)
    return ns, data[:4] + struct.pack("<iI", *divmod(ns, 10**9)) + data[12:]


@pytest.mark.parametrize("executor", ["events"])
def test_node_output_stamps_are_the_input_stamps(executor):
    events, _ = sim_events(duration=4.0, seed=3)
    restamped, imu_ns, all_ns = [], [], set()
    n_imu = 0
    for t, kind, data in events:
        ns, new = _restamp_event(kind, data, n_imu)
        all_ns.add(ns)
        if kind == "imu":
            imu_ns.append(ns)
            n_imu += 1
        restamped.append((t, kind, new))
    assert imu_ns[0] == SEC * 10**9 + NSEC - 1
    driver = Driver(DOMAIN, outputs=("state", "imu/corrected", "instrument_errors"))
    node = NodeProcess(DOMAIN, ros_args=["-p", "publish_rate:=0.0"],
                       own_args=["--executor", executor])
    try:
        assert node.wait_for_log("started", 30), node.output()
        assert driver.wait_for_node(timeout=20), node.output()
        driver.play(restamped)
        last = imu_ns[-1]

        def done() -> bool:
            m = driver.messages("instrument_errors")
            return bool(m) and m[-1].header.stamp.sec * 10**9 + m[-1].header.stamp.nanosec == last

        driver.wait_for(done, 15)
        out = {topic: [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                       for m in driver.messages(topic)]
               for topic in ("state", "imu/corrected", "instrument_errors")}
    finally:
        driver.close()
        if node.alive():
            assert node.stop(signal.SIGINT) == 0, node.output()[-3000:]
        assert no_traceback(node.output()), node.output()[-3000:]
    imu = set(imu_ns)
    states = out["state"]
    assert len(states) > 0.5 * len(imu_ns), node.output()[-2000:]
    for topic, stamps in out.items():
        # every output stamp is an input IMU stamp, to the ns; the first may instead be the
        # stamp of an initializing measurement newer than the IMU sample it arrived before
        # (DDS delivery order across topics varies; test_estimate_time_from_a_measurement_...)
        assert set(stamps[1:]) <= imu, (topic, sorted(set(stamps[1:]) - imu)[:5])
        assert stamps[0] in all_ns, topic
        assert len(set(stamps)) == len(stamps), topic  # no stamp twice
    assert out["imu/corrected"] == out["instrument_errors"] == states
    assert sum(_float_route(ns) != ns for ns in states) > 0.9 * len(states)
