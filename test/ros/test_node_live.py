"""The live node in a real process, driven over DDS (domain: ROS_DOMAIN_ID, else 71):
outputs, robustness, params.

Every test starts its own node process and streams a short simulated flight
(flight_state_estimator.sim) at its recorded rate (200 Hz IMU), or a
modified copy of it.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from node_harness import (
    Driver,
    NodeProcess,
    diag_status,
    kv,
    level,
    module_domain,
    no_traceback,
    sim_events,
    stamp_s,
    to_msg,
)

from flight_state_estimator.core.names import ERROR_NAMES
from flight_state_estimator.params import schema as params
from flight_state_estimator.ros import messages as rosmsgs

DOMAIN = module_domain(71)
NODE = "flight_state_estimator"


@pytest.fixture(scope="module")
def driver():
    d = Driver(DOMAIN)
    yield d
    d.close()


@pytest.fixture(scope="module")
def flight():
    events, res = sim_events(duration=12.0, seed=11)
    return events, res


@pytest.fixture
def node(request, driver):
    """Start a node (ros args: indirect parameter), wait until it is up."""
    args = list(getattr(request, "param", []))
    n = NodeProcess(DOMAIN, ros_args=args)
    driver.clear()
    try:
        assert n.wait_for_log("started", 30), n.output()
        assert driver.wait_for_node(timeout=20), "node not discovered:\n" + n.output()
        yield n
    finally:
        if n.alive():
            rc = n.stop(signal.SIGINT)
            assert rc == 0, n.output()[-3000:]
        assert no_traceback(n.output()), n.output()[-3000:]


def _window(events, t_from, t_to):
    t0 = events[0][0]
    return [e for e in events if t_from <= e[0] - t0 < t_to]


def _last_diag(driver, part, after=None):
    sts = diag_status(driver.messages("/diagnostics"), part)
    return sts[-1] if sts else None


def _errors(msg):
    return rosmsgs.values_from_instrument_errors(msg)


def _finite_outputs(driver):
    for m in driver.messages("state"):
        p = m.pose.pose
        vals = [p.position.z, p.orientation.x, p.orientation.w, m.twist.twist.linear.x,
                m.twist.twist.angular.y, *m.pose.covariance, *m.twist.covariance]
        assert all(math.isfinite(v) for v in vals)
    for m in driver.messages("instrument_errors"):
        assert all(math.isfinite(v) for v in _errors(m).values())


@pytest.mark.parametrize("node", [["-p", "publish_rate:=20.0", "-p", "world_frame:=odom"]], indirect=True)
def test_outputs_parameters_and_diagnostics(driver, node, flight):
    events, _ = flight
    driver.play(_window(events, 0, 4.0))
    assert driver.wait_for(lambda: len(driver.messages("/diagnostics")) >= 2, 5)
    states = driver.messages("state")
    imus = driver.messages("imu/corrected")
    errs = driver.messages("instrument_errors")
    assert len(states) > 40, node.output()
    # publish_rate 20 Hz in estimate time: ~20 per second of stamps, never the wall clock
    stamps = np.array([stamp_s(m) for m in states])
    imu_stamps = {round(e[0], 6) for e in events if e[1] == "imu"}
    assert all(round(s, 6) in imu_stamps for s in stamps)
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert 18.0 < rate < 22.0
    assert abs(stamps[-1] - time.time()) > 1e6  # the flight is stamped in 2023
    assert states[-1].header.frame_id == "odom" and states[-1].child_frame_id == "base_link"
    assert imus[-1].header.frame_id == "imu_link" and imus[-1].orientation_covariance[0] == -1
    assert [stamp_s(m) for m in errs] == list(stamps)
    st = errs[-1].status[0]
    assert st.name == "instrument_errors"
    keys = [v.key for v in st.values]
    n = 2 * len(ERROR_NAMES)
    assert keys[:n] == list(ERROR_NAMES) + [f"sigma_{n}" for n in ERROR_NAMES]
    _finite_outputs(driver)
    # the state: altitude near 1000 m, forward speed near 60 m/s
    s = states[-1]
    assert 900 < s.pose.pose.position.z < 1100 and 40 < s.twist.twist.linear.x < 80
    # diagnostics: every input OK while streaming
    for topic in ("/imu/data", "/air_data", "/altitude", "/attitude"):
        sts = diag_status(driver.messages("/diagnostics"), f"input {topic}")
        assert any(level(x) == 0 for x in sts), [(x.message, kv(x)) for x in sts]
    f = _last_diag(driver, ": filter")
    assert kv(f)["initialized"] == "true" and kv(f)["filter"] == "ekf"
    # every schema parameter is declared, with its value and a descriptor with range
    got = driver.get_params(list(params.PARAMETERS))
    assert got["publish_rate"] == 20.0 and got["world_frame"] == "odom"
    for name, spec in params.PARAMETERS.items():
        if name not in ("publish_rate", "world_frame"):
            assert got[name] == spec.default or (spec.unset_ok and math.isnan(got[name])), name
    from rcl_interfaces.srv import DescribeParameters

    req = DescribeParameters.Request()
    req.names = ["gate_sigma", "nis_window", "filter", "noise.ax"]
    res = driver.call(DescribeParameters, f"/{NODE}/describe_parameters", req)
    d = {x.name: x for x in res.descriptors}
    assert d["gate_sigma"].floating_point_range[0].from_value == 1.0
    assert d["gate_sigma"].floating_point_range[0].to_value == 1000.0
    assert d["nis_window"].integer_range[0].to_value == 100000
    assert "joint_ud" in d["filter"].additional_constraints
    assert "Read-only while running" in d["filter"].description
    assert d["noise.ax"].description


@pytest.mark.parametrize("node", [["-p", "publish_rate:=0.0"]], indirect=True)
def test_bad_values_rejected_and_counted(driver, node, flight):
    events, _ = flight
    good = _window(events, 0, 2.0)
    driver.play(good)
    t_last = good[-1][0]
    bad = []
    # build bad messages from good ones, stamped after the good part
    proto = {k: next(e for e in events if e[1] == k)[2] for k in ("imu", "air_data", "altitude",
                                                                   "attitude")}

    def msg(kind, dt):
        m = to_msg(kind, proto[kind])
        t = t_last + dt
        m.header.stamp = rosmsgs.stamp_from_seconds(t)
        return m

    faults = {"imu": [], "air_data": [], "altitude": [], "attitude": []}
    m = msg("imu", 0.001)
    m.angular_velocity.x = math.nan
    faults["imu"].append(m)
    m = msg("imu", 0.002)
    m.linear_acceleration.z = math.inf
    faults["imu"].append(m)
    m = msg("imu", 0.003)
    m.linear_acceleration.x = 1e7
    faults["imu"].append(m)
    m = msg("air_data", 0.001)
    m.vector.x = math.inf
    faults["air_data"].append(m)
    m = msg("air_data", 0.002)
    m.vector.x = -30.0
    faults["air_data"].append(m)
    m = msg("air_data", 0.003)
    m.vector.y = 40.0
    faults["air_data"].append(m)
    m = msg("altitude", 0.001)
    m.point.z = math.nan
    faults["altitude"].append(m)
    m = msg("altitude", 0.002)
    m.point.z = 1e9
    faults["altitude"].append(m)
    m = msg("attitude", 0.001)
    m.quaternion.x = math.nan
    faults["attitude"].append(m)
    m = msg("attitude", 0.002)
    m.quaternion.x = m.quaternion.y = m.quaternion.z = m.quaternion.w = 0.0
    faults["attitude"].append(m)
    m = msg("attitude", 0.003)
    m.quaternion.w = 7.0
    faults["attitude"].append(m)
    for kind, ms in faults.items():
        for m in ms:
            bad.append((kind, m))
    faults["imu"].append(b"\x00\x01\x00\x00" + b"\x00" * 12)  # truncated bytes
    bad.append(("imu", faults["imu"][-1]))
    for kind, m in bad:
        driver.publish(kind, m)
        time.sleep(0.002)
    # then the flight continues (stamps after the bad ones)
    rest = [(t + 0.01, k, d) for t, k, d in _window(events, 2.0, 4.0)]
    rest_msgs = []
    for t, k, d in rest:
        m = to_msg(k, d)
        m.header.stamp = rosmsgs.stamp_from_seconds(t + 0.01)
        rest_msgs.append((t, k, m))
    driver.play(rest_msgs)
    assert driver.wait_for(lambda: len(driver.messages("/diagnostics")) >= 3, 5)
    time.sleep(1.2)
    assert node.alive()
    for kind, topic in (("imu", "/imu/data"), ("air_data", "/air_data"),
                        ("altitude", "/altitude"), ("attitude", "/attitude")):
        st = _last_diag(driver, f"input {topic}")
        vals = kv(st)
        # the faults' reasons; "late" is left out: on a starved machine DDS can deliver a
        # good message after the reorder window, and dropping it then is the documented
        # behaviour (a flake seen once under 4 busy processes on 2 cores), not a fault here
        rejected = sum(int(v) for k, v in vals.items() if k.startswith("rejected_")
                       and k not in ("rejected_gate", "rejected_late"))
        assert rejected == len(faults[kind]), (topic, vals)
        assert int(vals["received"]) == int(vals["processed"]) + int(vals["rejected"])
    imu = kv(_last_diag(driver, "input /imu/data"))
    assert imu["rejected_non_finite"] == "2" and imu["rejected_out_of_range"] == "1"
    assert imu["rejected_malformed"] == "1"
    att = kv(_last_diag(driver, "input /attitude"))
    assert att["rejected_non_finite"] == "1" and att["rejected_bad_quaternion"] == "2"
    # the estimate went on and stayed finite
    states = driver.messages("state")
    assert stamp_s(states[-1]) > t_last + 1.5
    _finite_outputs(driver)


def test_imu_gap_reported_and_recovered(driver, node, flight):
    events, _ = flight
    before = _window(events, 0, 4.0)
    gap = [e for e in _window(events, 4.0, 6.0) if e[1] != "imu"]
    after = _window(events, 6.0, 9.0)
    driver.play(before)
    t_last_imu = max(e[0] for e in before if e[1] == "imu")
    last_before = driver.messages("instrument_errors")[-1]
    t_gap0 = time.monotonic()
    driver.play(gap)
    # during the gap: ERROR for the IMU, no state output
    sts = [s for s in diag_status(driver.messages("/diagnostics"), "input /imu/data")]
    assert any(level(s) == 2 for s in sts[-2:]), [(s.message) for s in sts]
    assert "IMU missing" in sts[-1].message or "stale" in sts[-1].message
    time.sleep(0.05)
    n_gap = len(driver.messages("state"))
    # no state during the gap: none stamped after the last IMU sample before it (the
    # states of the samples before it may still arrive late on a busy machine)
    in_gap = [stamp_s(m) for m in driver.messages("state") if stamp_s(m) > t_last_imu + 1e-6]
    assert in_gap == [], in_gap
    assert time.monotonic() - t_gap0 > 1.9
    n_diag = len(diag_status(driver.messages("/diagnostics"), "input /imu/data"))
    driver.play(after)
    time.sleep(1.2)
    states = driver.messages("state")
    assert len(states) > n_gap + 50
    assert stamp_s(states[-1]) > after[-10][0] - 0.1
    assert "IMU gap" in node.output()
    # recovered without a jump: instrument errors after the gap within 3 sigma of before
    errs = driver.messages("instrument_errors")
    first_after = next(m for m in errs if stamp_s(m) > after[0][0] - 1e-6)
    b, a = _errors(last_before), _errors(first_after)
    for n in ERROR_NAMES:
        assert abs(a[n] - b[n]) <= 3 * b[f"sigma_{n}"] + 1e-9, (n, b[n], a[n], b[f"sigma_{n}"])
    imu = kv(_last_diag(driver, "input /imu/data"))
    assert int(imu["imu_gaps"]) >= 1 and float(imu["longest_gap_s"]) > 1.9
    resumed = diag_status(driver.messages("/diagnostics"), "input /imu/data")[n_diag:]
    assert any(level(x) == 0 for x in resumed), [(level(x), x.message) for x in resumed]
    _finite_outputs(driver)


def test_time_jump_reset_then_hold(driver, node, flight):
    events, _ = flight
    part = _window(events, 0, 2.5)
    driver.play(part)
    t_end = stamp_s(driver.messages("state")[-1])
    driver.play(part)  # the same stamps again: a looping bag
    time.sleep(0.3)
    assert "jumped back" in node.output() and "estimate reset" in node.output()
    states = driver.messages("state")
    stamps = [stamp_s(m) for m in states]
    assert min(stamps[len(stamps) // 2:]) < t_end - 1.0  # it restarted at the old stamps
    assert driver.wait_for(
        lambda: int(kv(_last_diag(driver, ": filter"))["time_jumps"]) == 1, 3)
    f = kv(_last_diag(driver, ": filter"))
    assert f["resets"] == "1" and "time_jump" in f["last_event"]
    # now hold: set the live parameter, loop again: nothing older is processed
    res = driver.set_params({"time_jump_policy": "hold"})
    assert res[0].successful, res[0].reason
    n = len(driver.messages("state"))
    driver.play(part[: len(part) // 2])
    time.sleep(0.3)
    assert "holding" in node.output()
    assert len(driver.messages("state")) == n  # no output from the held (older) stamps
    imu = kv(_last_diag(driver, "input /imu/data"))
    assert int(imu.get("rejected_time_jump_hold", "0")) > 100
    _finite_outputs(driver)


def _offline(events, keep, until):
    """Estimates of the offline path (same Sequencer) on the events that `keep` accepts."""
    from flight_state_estimator.core.estimator import FlightEstimator
    from flight_state_estimator.core.sequencer import Sequencer
    from flight_state_estimator.ros.convert import sample_from_msg

    est = FlightEstimator(params.defaults())
    out = []
    seq = Sequencer(est, 0.05, on_estimate=out.append)
    for e in events:
        if e[0] > until:
            break
        if keep(e):
            seq.push(sample_from_msg(e[1], to_msg(e[1], e[2])))
    return {round(x.t, 6): x for x in out}


def test_air_data_stops_coasts_and_warns(driver, node, flight):
    events, _ = flight
    driver.play(_window(events, 0, 5.0))
    s0 = driver.messages("state")[-1]
    var0 = np.diag(np.reshape(s0.twist.covariance, (6, 6)))[:3]
    n_diag = len(driver.messages("/diagnostics"))
    driver.play([e for e in _window(events, 5.0, 8.0) if e[1] != "air_data"])
    time.sleep(0.1)
    during = driver.messages("/diagnostics")[n_diag:]
    s1 = driver.messages("state")[-1]
    t1 = stamp_s(s1)
    assert t1 > stamp_s(s0) + 2.9  # it kept estimating on the IMU
    var1 = np.diag(np.reshape(s1.twist.covariance, (6, 6)))[:3]
    assert np.all(np.isfinite(var0))
    # u, v, w are less certain than they would be with the air data (altitude and attitude
    # still inform u through h' and the gravity terms, so sigma_u grows least: measured
    # 1.2x the variance with air data, v 12x, w 3.5x)
    with_air = _offline(events, lambda e: True, t1 + 1e-6)[round(t1, 6)]
    var_air = with_air.sigma()[:3] ** 2
    assert var1[0] > 1.1 * var_air[0] and np.all(var1[1:] > 2.0 * var_air[1:]), (var1, var_air)
    air = diag_status(during, "input /air_data")
    assert any(level(x) == 1 and "stale" in x.message for x in air), [x.message for x in air]
    assert all(level(x) == 0 for x in diag_status(during, "input /imu/data"))
    _finite_outputs(driver)


@pytest.mark.parametrize("node", [["-p", "publish_rate:=10.0", "-p", "diagnostics_rate:=4.0"]],
                         indirect=True)
def test_burst_of_10000_imu_messages(driver, node, flight):
    """A driver's backlog: 10,000 IMU messages at the flight's own rate (200 Hz stamps, 50 s
    of them) published back to back. The node takes what its queue and the transport keep,
    stays within its memory and goes on afterwards; what was lost before it is
    missing_estimated, within a few % of what the publisher knows it lost (the holes
    arrived back to back: losses, not silences)."""
    import psutil

    events, _ = flight
    part = _window(events, 0, 2.0)
    driver.play(part)
    proc = psutil.Process(node.pid)
    rss0 = proc.memory_info().rss
    imu = next(e for e in events if e[1] == "imu")
    period = 1.0 / 200.0
    m = to_msg("imu", imu[2])
    ax = m.linear_acceleration.x
    t = events[0][0] + 2.0
    n_burst = 10_000
    for i in range(n_burst):  # a live sensor: no two samples equal (not a stuck IMU)
        m.header.stamp = rosmsgs.stamp_from_seconds(t + i * period)
        m.linear_acceleration.x = ax + 1e-4 * (i % 7)
        driver.publish("imu", m)
    time.sleep(1.5)
    assert node.alive()
    rss1 = proc.memory_info().rss
    assert rss1 - rss0 < 100e6, (rss0, rss1)
    # it still works afterwards (stamps continue after the burst's)
    rest = []
    for tt, k, d in _window(events, 3.0, 5.0):
        mm = to_msg(k, d)
        mm.header.stamp = rosmsgs.stamp_from_seconds(tt + n_burst * period)
        rest.append((tt, k, mm))
    n = len(driver.messages("state"))
    driver.play(rest)
    time.sleep(1.0)
    assert len(driver.messages("state")) > n + 10
    _finite_outputs(driver)
    vals = kv(_last_diag(driver, "input /imu/data"))
    published = sum(1 for e in part if e[1] == "imu") + n_burst + sum(
        1 for e in rest if e[1] == "imu")
    lost = published - int(vals["messages"])
    missing = int(vals.get("missing_estimated", 0))
    assert lost >= 0, (published, vals)
    assert abs(missing - lost) <= 0.03 * lost + 5, (lost, missing, vals)


def test_invalid_parameters_rejected_live(driver, node, flight):
    events, _ = flight
    driver.play(_window(events, 0, 1.5))
    cases = {
        "noise.ax": -1.0,  # invalid value (must be >= 1e-05)
        "filter": "joint_ud",  # cannot change while running
        "gate_sigma": 5000.0,  # out of the descriptor's range
        "time_jump_policy": "rewind",  # not a choice
        "nis_window": 0,
        "relinearize": True,  # offline only: cannot change while running
        "delay.attitude": -0.01,  # below the range
        "air_data_position.x": 500.0,  # beyond the range
    }
    for name, value in cases.items():
        (r,) = driver.set_params({name: value})
        assert not r.successful, name
        assert r.reason, name
    (r,) = driver.set_params({"filter": "joint_ud"})
    assert "cannot change while running" in r.reason
    (r,) = driver.set_params({"noise.ax": -1.0})
    assert "noise.ax" in r.reason and "out of range" in r.reason  # the descriptor's range
    (r,) = driver.set_params({"noise.ax": 0.0})  # below the smallest computable noise
    assert not r.successful and "noise.ax" in r.reason and "out of range" in r.reason, r.reason
    (r,) = driver.set_params({"gravity": 9.81})
    assert not r.successful and "cannot change while running: gravity" in r.reason
    got = driver.get_params(list(cases))
    assert got == {k: params.PARAMETERS[k].default for k in cases}
    # valid live changes apply
    res = driver.set_params({"noise.ax": 0.08, "gate_sigma": 4.0, "estimate.scale_r": False,
                             "publish_rate": 10.0, "air_data_position.x": 1.5,
                             "delay.attitude": 0.01, "altitude_scale_sigma": 0.02,
                             "altitude_isa_deviation": 10.0})
    assert all(r.successful for r in res), [r.reason for r in res]
    assert driver.get_params(["noise.ax", "estimate.scale_r", "air_data_position.x",
                              "delay.attitude", "altitude_scale_sigma"]) == {
        "noise.ax": 0.08, "estimate.scale_r": False, "air_data_position.x": 1.5,
        "delay.attitude": 0.01, "altitude_scale_sigma": 0.02}
    driver.clear()
    driver.play(_window(events, 1.5, 3.5))
    time.sleep(0.2)
    states = driver.messages("state")
    stamps = [stamp_s(m) for m in states]
    assert 15 <= len(stamps) <= 25  # 10 Hz over 2 s
    errs = driver.messages("instrument_errors")
    e = _errors(errs[-1])
    assert e["sigma_scale_r"] == 0.0  # held at its initial value
    assert node.alive()
    _finite_outputs(driver)


def test_reset_service(driver, node, flight):
    from std_srvs.srv import Trigger

    events, _ = flight
    driver.play(_window(events, 0, 1.5))
    res = driver.call(Trigger, f"/{NODE}/reset", Trigger.Request())
    assert res.success and "reset" in res.message
    n = len(driver.messages("state"))
    driver.play(_window(events, 1.5, 3.0))
    time.sleep(0.3)
    assert len(driver.messages("state")) > n + 20
    assert "reset by service call" in node.output()
    assert driver.wait_for(lambda: kv(_last_diag(driver, ": filter"))["resets"] == "1", 3)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_clean_shutdown(driver, sig, flight):
    events, _ = flight
    n = NodeProcess(DOMAIN)
    try:
        assert n.wait_for_log("started", 30), n.output()
        assert driver.wait_for_node(timeout=20)
        driver.play(_window(events, 0, 1.0))
        t0 = time.monotonic()
        rc = n.stop(sig, timeout=10)
        assert rc == 0, n.output()
        assert time.monotonic() - t0 < 5
        assert no_traceback(n.output()), n.output()
    finally:
        n.kill()


def test_bad_params_file_exits_with_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("flight_state_estimator:\n  ros__parameters:\n    noise:\n      ax: -1.0\n")
    n = NodeProcess(DOMAIN, ros_args=["--params-file", str(bad)])
    rc = n.proc.wait(30)
    n.stop()
    out = n.output()
    assert rc != 0
    assert "noise.ax" in out and "must be >= 1e-05" in out and no_traceback(out), out
    typo = tmp_path / "typo.yaml"
    typo.write_text("flight_state_estimator:\n  ros__parameters:\n    gate_sigmaa: 3.0\n")
    n = NodeProcess(DOMAIN, ros_args=["--params-file", str(typo)])
    rc = n.proc.wait(30)
    n.stop()
    out = n.output()
    assert rc != 0 and "gate_sigmaa" in out and "did you mean gate_sigma" in out, out
    broken = tmp_path / "broken.yaml"
    broken.write_text("flight_state_estimator: [ros__parameters\n")
    n = NodeProcess(DOMAIN, ros_args=["--params-file", str(broken)])
    rc = n.proc.wait(30)
    n.stop()
    out = n.output()
    assert rc != 0 and no_traceback(out) and "error" in out.lower(), out
    assert len(out.strip().splitlines()) <= 3, out


def test_relinearize_at_start_warns_and_runs_single_pass():
    """The same YAML feeds the replay: relinearize true must not stop the node; it says
    that it runs a single pass."""
    n = NodeProcess(DOMAIN, ros_args=["-p", "relinearize:=true"])
    try:
        assert n.wait_for_log("started:"), n.output()
        assert n.wait_for_log("relinearize is true"), n.output()
        assert n.alive() and no_traceback(n.output())
    finally:
        n.stop()
