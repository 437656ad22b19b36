"""The shipped demo bag played to the live node: /diagnostics' filter status is OK from the
initialization to the end, WARN (not ERROR) while it waits for its first messages, and the
node publishes ``air_velocity``, the state's twist in ``base_frame``.

The bag is played by a test driver at twice its speed (34 s; the node's checks are on the
stamps and the update counts, not on the wall clock, except the inputs' ages).
"""

from __future__ import annotations

import signal

from node_harness import (
    REPO,
    Driver,
    NodeProcess,
    diag_status,
    kv,
    level,
    module_domain,
    no_traceback,
)

from flight_state_estimator.ros import bagio

DOMAIN = module_domain(71)
KIND = {"/imu/data": "imu", "/air_data": "air_data", "/altitude": "altitude",
        "/attitude": "attitude"}
OK, WARN = 0, 1


def _demo_events() -> list[tuple[float, str, bytes]]:
    return [(ts * 1e-9, KIND[topic], bytes(data))
            for topic, _typ, ts, data in bagio.iter_messages(REPO / "bags" / "demo", raw=True)
            if topic in KIND]


def test_demo_diagnostics_ok_and_air_velocity():
    events = _demo_events()
    assert len(events) == 22100
    driver = Driver(DOMAIN, outputs=("state", "air_velocity", "/diagnostics"))
    node = NodeProcess(DOMAIN)
    try:
        assert node.wait_for_log("started", 60), node.output()
        assert driver.wait_for_node(timeout=30), node.output()
        # a report or two before any message: waiting is a WARN, not an ERROR
        assert driver.wait_for(lambda: diag_status(driver.messages("/diagnostics"), "filter"),
                               10)
        driver.play(events, rate=2.0)
        last_stamp = events[-1][0]
        driver.wait_for(lambda: any(
            float(kv(s).get("estimate_time", "0") or 0) >= last_stamp - 0.05
            for s in diag_status(driver.messages("/diagnostics"), "filter")
            if kv(s).get("estimate_time") != "none"), 10)
        filt = diag_status(driver.messages("/diagnostics"), "filter")
        states = driver.messages("state")
        airs = driver.messages("air_velocity")
    finally:
        driver.close()
        if node.alive():
            assert node.stop(signal.SIGINT) == 0, node.output()[-3000:]
        assert no_traceback(node.output()), node.output()[-3000:]
    before = [s for s in filt if kv(s)["initialized"] == "false"]
    after = [s for s in filt if kv(s)["initialized"] == "true"]
    assert before and all(level(s) == WARN for s in before), [
        (level(s), s.message) for s in before]
    assert len(after) >= 25, len(after)
    bad = [(kv(s)["estimate_time"], level(s), s.message) for s in after if level(s) != OK]
    assert not bad, bad
    assert kv(after[-1])["verdict"] == "ok"
    # air_velocity: the state's twist, in the body frame, at the same stamps
    assert len(airs) > 0.9 * len(states) > 1000
    by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in states}
    matched = 0
    for a in airs:
        st = by_stamp.get((a.header.stamp.sec, a.header.stamp.nanosec))
        if st is None:
            continue
        matched += 1
        assert a.header.frame_id == "base_link"
        assert a.twist.twist.linear.x == st.twist.twist.linear.x
        assert a.twist.twist.angular.z == st.twist.twist.angular.z
        assert list(a.twist.covariance) == list(st.twist.covariance)
    assert matched > 0.9 * len(airs)
