"""The replay's fast paths give the same results as the reference code they stand for.

- csvformat.format_rows == Python's "%.6f,%.9g,..." formatting, byte for byte;
- bagio.decode_fixed == rosbags deserialization (and flags what it cannot decode);
- convert.samples_from_fields == convert.sample_from_fields, message by message;
- the compiled covariance-filter steps and the fused aircraft steps == the numpy path;
- cdr.CdrEncoder.encode_batch == the per-estimate CdrEncoder methods, byte for byte;
- estimator.corrected_imu_covariance == J P J^T + diag (the formula it stands for);
- a replay with FSE_NO_NUMBA=1 (numpy everywhere) == the compiled replay.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from replay_util import read_arrays, rewrite

from flight_state_estimator.core import jit
from flight_state_estimator.core.estimator import FlightEstimator, corrected_imu_covariance
from flight_state_estimator.core.filters import make_filter
from flight_state_estimator.core.models import _jit
from flight_state_estimator.core.models.aircraft import AircraftModel, AircraftOutputs
from flight_state_estimator.core.names import (
    N_AUG,
    N_ERROR,
    N_INPUT,
    N_STATE,
    OUTPUT_BIAS0,
    STATIC_ALPHA0,
    VANE_SCALE0,
)
from flight_state_estimator.core.sequencer import InvalidSample, Sequencer
from flight_state_estimator.params.files import resolve
from flight_state_estimator.replay import csvformat
from flight_state_estimator.replay import pipeline as replay
from flight_state_estimator.replay.sinks import CSV_COLUMNS
from flight_state_estimator.ros import bagio, convert

ROOT = Path(__file__).resolve().parents[2]
needs_numba = pytest.mark.skipif(not jit.HAVE_NUMBA, reason="numba not installed")


# ------------------------------------------------------------------------ CSV text
def _python_rows(block: np.ndarray) -> str:
    fmt = csvformat.row_format(block.shape[1])
    return "".join(fmt % tuple(r) for r in block.tolist())


def test_format_rows_equals_python_formatting():
    rng = np.random.default_rng(5)
    n = 20000
    d = rng.integers(100_000_000, 999_999_999, n).astype(float)
    e = rng.integers(-40, 50, n)
    parts = [
        rng.uniform(-10, 10, n) * 10.0 ** rng.integers(-45, 60, n),  # every magnitude
        d * 10.0 ** (e - 8),  # 9-digit decimals
        (d + 0.5) * 10.0 ** (e - 8),  # and the ties between them, and their neighbours
        np.nextafter((d + 0.5) * 10.0 ** (e - 8), np.inf),
        np.nextafter((d + 0.5) * 10.0 ** (e - 8), -np.inf),
        rng.integers(-10**12, 10**12, n).astype(float),
        10.0 ** np.arange(-40, 60), -(10.0 ** np.arange(-40, 60)),
        np.nextafter(10.0 ** np.arange(-40, 60), 0.0),
        [0.0, -0.0, math.nan, math.inf, -math.inf, 5e-324, 1e308, 1e-4, 9.999999995e-5,
         999999999.5, 123456789.5, 0.1, 0.5, 1.5],
    ]
    vals = np.concatenate([np.asarray(p, float) for p in parts])
    rng.shuffle(vals)
    block = vals[: vals.size // 48 * 48].reshape(-1, 48)
    t = rng.uniform(0.0, 2e9, block.shape[0])
    t[:12] = [0.0, -0.0, 1.0000005, 0.9999995, 2.5e-7, 1e15, -3.25, -1e-7, 1700000000.1234565,
              12.0000005, math.nan, 1.5e-6]
    block = np.column_stack([t, block])
    assert csvformat.format_rows(block) == _python_rows(block)
    assert csvformat.format_rows(block[:0]) == ""


def test_replay_csv_is_the_python_formatting(tiny_bag, tmp_path):
    replay.replay_bag(tiny_bag, tmp_path / "o", report=False, write_bag=False)
    text = (tmp_path / "o" / "estimates.csv").read_text()
    header, _, body = text.partition("\n")
    assert header == ",".join(CSV_COLUMNS)
    rows = np.loadtxt(tmp_path / "o" / "estimates.csv", delimiter=",", skiprows=1)
    assert body == _python_rows(rows)  # the printed numbers read back print the same


# ------------------------------------------------------------------ bag decoding
def test_decode_fixed_equals_rosbags(tiny_bag):
    by_topic: dict[str, list] = {}
    for topic, typ, _ts, data in bagio.iter_messages(tiny_bag, raw=True):
        by_topic.setdefault(topic, []).append((typ, data))
    assert len(by_topic) == 4
    for topic, items in by_topic.items():
        kind = bagio.topic_kind(topic)
        batch = bagio.decode_fixed([d for _, d in items], bagio.N_FLOATS[kind])
        assert batch.ok.all()
        for i in range(0, len(items), 7):
            msg = bagio.deserialize(items[i][1], items[i][0])
            assert batch.stamp_s[i] == convert.stamp_seconds(msg.header)
            assert batch.frame_ids[i] == msg.header.frame_id
            cols = convert.FIELD_COLUMNS[kind]
            got = convert.sample_from_fields(kind, batch.stamp_s[i], batch.values[i, list(cols)])
            assert got == convert.sample_from_msg(kind, msg)


def test_decode_fixed_flags_what_it_cannot_decode():
    vals = np.arange(12.0).reshape(4, 3)
    good = bagio.encode_stamped_batch([1, 2, 3, 4], "base_link", vals)
    other = bagio.encode_stamped_batch([5], "a_longer_frame_id", vals[:1])[0]
    big_endian = b"\x00\x00" + good[1][2:]
    short = good[2][:-8]
    no_nul = bytearray(good[3])
    no_nul[16 + len("base_link")] = 65
    datas = [good[0], other, big_endian, short, bytes(no_nul), good[1]]
    b = bagio.decode_fixed(datas, 3)
    assert b.ok.tolist() == [True, False, False, False, False, True]
    assert b.values[5].tolist() == [3.0, 4.0, 5.0] and b.stamp_s[5] == 2e-9
    assert b.frame_ids[0] == "base_link"
    assert not bagio.decode_fixed([b"\x00\x01"], 3).ok.any()
    with pytest.raises(bagio.BagError, match="cannot read bag"):
        bagio.deserialize(short, "geometry_msgs/msg/Vector3Stamped", "x")


def test_replay_falls_back_to_rosbags_for_other_layouts(tiny_bag, tmp_path,
                                                        monkeypatch):
    """Messages of another length (here: another frame_id) are deserialized by rosbags and
    give the same estimates as the one-message-at-a-time path."""
    calls = []
    real = bagio.deserialize
    monkeypatch.setattr(bagio, "deserialize", lambda *a: calls.append(1) or real(*a))
    arrays = read_arrays(tiny_bag)
    bag = tmp_path / "mixed"
    # every third IMU message with a longer frame id (another length)
    d = arrays["imu"]
    data = bagio.encode_stamped_batch(d["stamp_ns"], "imu_link", d["values"])
    odd = bagio.encode_stamped_batch(d["stamp_ns"], "imu_link_with_a_long_name", d["values"])
    data = [o if i % 3 == 0 else x for i, (x, o) in enumerate(zip(data, odd, strict=True))]
    tds = [bagio.TopicData(bagio.BAG_TOPICS[k], bagio.INPUT_TYPES[k], arrays[k]["bag_ns"],
                           bagio.encode_stamped_batch(arrays[k]["stamp_ns"], bagio.FRAME_IDS[k],
                                                      arrays[k]["values"]))
           for k in ("air_data", "altitude", "attitude")]
    tds.append(bagio.TopicData(bagio.BAG_TOPICS["imu"], bagio.INPUT_TYPES["imu"], d["bag_ns"],
                               data))
    bagio.write_bag(bag, tds)
    got = []
    replay.replay_bag(bag, tmp_path / "a", report=False, write_bag=False,
                      on_estimate=lambda e: got.append((e.t, e.z.copy())))
    assert len(calls) == (len(data) + 2) // 3
    p = resolve()
    want = []
    seq = Sequencer(FlightEstimator(p), p["reorder_window"],
                    on_estimate=lambda e: want.append((e.t, e.z.copy())))
    kinds = {v: k for k, v in bagio.BAG_TOPICS.items()}
    for topic, _typ, _ts, msg in bagio.iter_messages(bag):
        convert.push_message(seq, kinds[topic], msg, "flu", False)
    assert len(got) == len(want) > 0
    assert all(a[0] == b[0] and np.array_equal(a[1], b[1]) for a, b in zip(got, want, strict=True))


# ------------------------------------------------------------------ conversion
@pytest.mark.parametrize("frame", ["flu", "frd"])
def test_samples_from_fields_equal_one_at_a_time(frame):
    rng = np.random.default_rng(2)
    t = (1000.0 + np.arange(50) * 0.005).tolist()
    cases = {"imu": rng.normal(size=(50, 6)), "air_data": rng.normal(size=(50, 3)),
             "altitude": rng.normal(size=(50, 1)), "attitude": rng.normal(size=(50, 4))}
    cases["attitude"][:40] /= np.linalg.norm(cases["attitude"][:40], axis=1)[:, None]
    cases["attitude"][45] = [math.nan, 0.0, 0.0, 1.0]
    cases["air_data"][3, 1] = math.nan
    ns = [1_700_000_000_123_456_789 + 5_000_000 * i for i in range(50)]
    secs = [(n // 10**9) + (n % 10**9) * 1e-9 for n in ns]
    for kind, fields in cases.items():
        for stamps, stamps_ns in ((t, None), (secs, ns)):  # float seconds, or with their ns
            got = convert.samples_from_fields(kind, stamps, fields, frame, stamps_ns=stamps_ns)
            for i, (ti, f, g) in enumerate(zip(stamps, fields, got, strict=True)):
                try:
                    want = convert.sample_from_fields(kind, ti, f.tolist(), frame)
                except InvalidSample as exc:
                    assert isinstance(g, InvalidSample) and g.reason == exc.reason
                    continue
                assert g == want or (kind == "air_data" and str(g) == str(want))  # NaN != NaN
                if stamps_ns is not None:
                    assert g.stamp.ns == g.stamp_ns == ns[i] and float(g.stamp) == ti


# ------------------------------------------------------------ compiled filter steps
def _state(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    z = np.concatenate([[55.0, 1.5, 3.0, 0.08, -0.2, 1234.5], rng.normal(0, 0.02, N_ERROR)])
    A = rng.normal(size=(N_AUG, N_AUG))
    P = A @ A.T * 1e-4 + np.eye(N_AUG) * 1e-5
    return z, 0.5 * (P + P.T)


def _model() -> AircraftModel:
    rw = np.zeros(N_ERROR)
    rw[[1, 7, 15]] = 1e-4
    return AircraftModel(9.80665, np.full(6, 0.01), np.array([0.1, 0.1, 0.1, 0, 1e-3, 0.1]), rw)


def _filters(seed: int, fixed: tuple[int, ...] = ()):
    z, P = _state(seed)
    out = []
    for _ in range(2):
        f = make_filter("ekf", z, P, _model(), AircraftOutputs(), N_STATE, gate_sigma=3.0)
        for i in fixed:
            f.set_fixed(i, True)
        out.append(f)
    return out


@needs_numba
@pytest.mark.parametrize("seed,fixed", [(0, ()), (1, (N_STATE + 12,)), (2, (3, N_STATE + 2))])
def test_compiled_ekf_steps_equal_numpy(monkeypatch, seed, fixed):
    """cov_predict / cov_update (generic kernels) against the numpy path, step by step
    (each step from the same state: the difference of one step, to ~1e-12)."""
    a, b = _filters(seed, fixed)
    rng = np.random.default_rng(seed + 10)
    meas = AircraftOutputs()

    def same(f: object, g: object) -> None:
        scale = np.sqrt(np.diag(g.covariance()))
        assert np.all(np.abs(f.z - g.z) <= 1e-12 * np.maximum(np.abs(g.z), scale) + 1e-300)
        s2 = np.outer(scale, scale) + 1e-300
        assert np.max(np.abs(f.covariance() - g.covariance()) / s2) < 1e-12

    def sync() -> None:
        b._z, b._P = a._z.copy(), a._P.copy()

    for k in range(60):
        u = np.array([0.3, 0.1, -9.7, 0.02, 0.05, -0.01]) + rng.normal(0, 0.05, 6)
        sync()
        for flag, f in ((True, a), (False, b)):
            monkeypatch.setattr(jit, "USE_NUMBA", flag)
            assert f.predict(u, 0.005)
        same(a, b)
        ch = [np.array([1, 2, 3]), np.array([0]), np.array([4, 5])][k % 3]
        y = meas.predict(a.z, ch)[0] + rng.normal(0, 0.01 if k % 7 else 0.5, ch.size)
        ra, rb = [], []
        sync()
        for flag, f, r in ((True, a, ra), (False, b, rb)):
            monkeypatch.setattr(jit, "USE_NUMBA", flag)
            r.append(f.update(y, ch, np.full(ch.size, 1e-4)))
        assert ra[0].accepted.tolist() == rb[0].accepted.tolist()
        assert ra[0].applied == rb[0].applied
        sd = np.sqrt(np.diag(rb[0].S))
        assert np.max(np.abs(ra[0].S - rb[0].S) / np.outer(sd, sd)) < 1e-12
        same(a, b)
    assert a.counters == b.counters
    assert 0 < a.counters["rejected_gate"] < a.counters["updates"]
    for i in fixed:
        assert a.sigma()[i] == 0.0 and a.z[i] == b.z[i]


@needs_numba
def test_compiled_update_refusals_and_gate_counts(monkeypatch):
    for flag in (True, False):
        monkeypatch.setattr(jit, "USE_NUMBA", flag)
        f = _filters(3)[0]
        z0 = f.z
        r = f.update(np.array([math.nan]), np.array([0]), np.array([1.0]))  # nu not finite
        assert not r.applied and not r.accepted.any()
        assert f.counters["refused_nonfinite"] == 1
        y = AircraftOutputs().predict(f.z, np.array([1, 2]))[0] + np.array([0.05, 5.0])
        r = f.update(y, np.array([1, 2]), np.array([1e-4, 1e-4]))  # alpha far out: gated
        assert r.applied and r.accepted.tolist() == [True, False]
        assert f.counters["rejected_gate"] == 1
        assert not np.array_equal(f.z, z0)


@needs_numba
@pytest.mark.parametrize("fixed", [(), (N_STATE + 7,), (2,)])
def test_fused_time_update_equals_propagate(fixed):
    """The estimator's fused model step (_jit.propagate_covariance_kernel) == propagate +
    the filters' hold-fixed + A P A^T + Gamma diag(q) Gamma^T, to round-off."""
    model = _model()
    rng = np.random.default_rng(7)
    z, P = _state(4)
    fixed_mask = np.zeros(N_AUG, bool)
    fixed_mask[list(fixed)] = True
    fixed_value = np.where(fixed_mask, z, 0.0)
    P[fixed_mask, :] = 0.0
    P[:, fixed_mask] = 0.0
    for _ in range(20):
        u = np.array([0.3, 0.1, -9.7, 0.02, 0.05, -0.01]) + rng.normal(0, 0.05, 6)
        zn, A, G, q = model.propagate_numpy(z, u, 0.005)
        zn[fixed_mask] = fixed_value[fixed_mask]
        A[fixed_mask, :] = 0.0
        A[fixed_mask, fixed_mask] = 1.0
        G[fixed_mask, :] = 0.0
        Pn = A @ P @ A.T + (G * q) @ G.T
        Pn = 0.5 * (Pn + Pn.T)
        zf, Pf = z.copy(), P.copy()
        assert _jit.propagate_covariance_kernel(
            zf, Pf, u, 0.005, model.g, model.input_var, model._pn_idx, model._pn_var,
            model._rw_idx, model._rw_var, fixed_mask, fixed_value)
        np.testing.assert_allclose(zf, zn, rtol=1e-12, atol=1e-14)
        s = np.sqrt(np.outer(np.diag(Pn), np.diag(Pn))) + 1e-300
        assert np.max(np.abs(Pf - Pn) / s) < 1e-12
        assert np.array_equal(Pf, Pf.T)
        z, P = zn, Pn
    zb, Pb = z.copy(), P.copy()
    assert not _jit.propagate_covariance_kernel(  # a NaN input: refused, nothing changed
        z, P, np.full(6, math.nan), 0.005, model.g, model.input_var, model._pn_idx,
        model._pn_var, model._rw_idx, model._rw_var, fixed_mask, fixed_value)
    assert np.array_equal(z, zb) and np.array_equal(P, Pb)


@needs_numba
def test_innovation_kernel_equals_predict_and_residual():
    meas = AircraftOutputs()
    rng = np.random.default_rng(9)
    z, _ = _state(5)
    for ch in (np.arange(6), np.array([1, 2, 3]), np.array([4, 5]), np.array([0])):
        y = meas.predict(z, ch)[0] + rng.normal(0, 4.0, ch.size)  # some beyond +-pi: wrapped
        nu, H = _jit.innovation_kernel(z, y, ch, OUTPUT_BIAS0, VANE_SCALE0, STATIC_ALPHA0)
        y_pred, H0 = meas.predict_numpy(z, ch)
        np.testing.assert_allclose(nu, meas.residual(y, y_pred, ch), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(H, H0, rtol=1e-13, atol=1e-15)


# -------------------------------------------------------------- output messages
def test_encode_batch_equals_per_estimate_methods():
    from test_node_rosmsgs import _estimate

    from flight_state_estimator.core.stamps import Stamp
    from flight_state_estimator.ros import cdr

    es = []
    for seed, psi in ((1, 0.3), (2, math.nan), (3, -2.0), (4, 1.0), (5, 3.1)):
        e = _estimate(seed, psi)
        # stamps that float seconds cannot hold exactly (and one just below a second)
        e.t = Stamp(1_700_000_000 * 10**9 + seed * 123_456_789
                    + (999_999_999 - seed * 123_456_789 if seed == 4 else 0))
        es.append(e)
    frames = ["imu_link", "imu_link", "x", "imu_link", "abcdefgh"]
    for frame in ("flu", "frd"):
        for include_states in (False, True):
            enc = cdr.CdrEncoder("map", "base_link", frame, message="ekf",
                                     include_states=include_states)
            P = np.array([e.P for e in es])
            for fids in (frames, ["imu_link"] * len(es)):
                # all of P, or what the replay sends its bag writer: the state rows, the
                # columns 0..17 and the diagonal
                for Pb, diag in ((P, None), (P[:, :6, :18].copy(),
                                             np.diagonal(P, axis1=1, axis2=2).copy())):
                    st, im, di = enc.encode_batch(
                        np.array([e.t.ns for e in es]), np.array([e.z for e in es]), Pb,
                        np.array([e.psi for e in es]), np.array([e.imu_corrected for e in es]),
                        np.array([e.imu_corrected_cov for e in es]), fids, p_diag=diag)
                    for i, e in enumerate(es):
                        assert st[i] == enc.state(e)
                        assert im[i] == enc.imu_corrected(e, fids[i])
                        assert di[i] == enc.instrument_errors(e)
                        assert st[i][4:12] == im[i][4:12] == di[i][4:12] == struct.pack(
                            "<iI", *divmod(e.t.ns, 10**9))
    with pytest.raises(TypeError, match="integer nanoseconds"):
        enc.encode_batch(np.array([e.t for e in es]), np.array([e.z for e in es]), P,
                         np.array([e.psi for e in es]), np.array([e.imu_corrected for e in es]),
                         np.array([e.imu_corrected_cov for e in es]), frames)


def test_corrected_imu_covariance_is_j_p_jt():
    rng = np.random.default_rng(4)
    z, P = _state(6)
    a = rng.normal(size=6)
    iv = np.array([1e-4, 2e-4, 3e-4, 1e-6, 2e-6, 3e-6])
    inv = 1.0 / (1.0 + z[N_STATE + N_INPUT : N_STATE + 2 * N_INPUT])
    J = np.hstack([np.diag(-inv), np.diag(-a * inv)])
    Pbs = P[N_STATE : N_STATE + 2 * N_INPUT, N_STATE : N_STATE + 2 * N_INPUT]
    want = J @ Pbs @ J.T + np.diag(iv * inv**2)
    got = corrected_imu_covariance(P, z, a, iv)
    np.testing.assert_allclose(got, 0.5 * (want + want.T), rtol=1e-13, atol=1e-20)
    stacked = corrected_imu_covariance(np.stack([P, 2 * P]), np.stack([z, z]),
                                       np.stack([a, a]), iv)
    assert np.array_equal(stacked[0], got)


# ------------------------------------------------------------------ numpy path
@needs_numba
def test_replay_without_numba_gives_the_same_numbers(tiny_bag, tmp_path):
    fast = replay.replay_bag(tiny_bag, tmp_path / "fast", report=False, write_bag=False)
    code = ("import sys, json; from flight_state_estimator.replay import pipeline as replay; "
            "s = replay.replay_bag(sys.argv[1], sys.argv[2], report=False, write_bag=False); "
            "print(json.dumps({'final': s['final'], 'sigma': s['sigma']}))")
    env = {**os.environ, "FSE_NO_NUMBA": "1", "PYTHONPATH": str(ROOT)}
    res = subprocess.run([sys.executable, "-c", code, str(tiny_bag), str(tmp_path / "slow")],
                         capture_output=True, text=True, env=env, cwd=ROOT, check=True)
    slow = json.loads(res.stdout.strip().splitlines()[-1])
    for name, v in fast["final"].items():
        scale = max(abs(v), fast["sigma"][name], 1e-300)
        assert abs(slow["final"][name] - v) / scale < 1e-9, name
        assert slow["sigma"][name] == pytest.approx(fast["sigma"][name], rel=1e-9, abs=1e-300)


def test_bag_writer_process_imports_stay_light():
    """The output-bag writer process imports neither the estimator nor numba nor scipy."""
    code = ("import sys; from flight_state_estimator.replay import bagwriter; from flight_state_estimator.ros import cdr; "
            "cdr.CdrEncoder(); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'scipy') "
            "or m == 'flight_state_estimator.core.estimator'))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, check=True)
    assert res.stdout.strip() == "[]"


def test_encoder_names_are_instrument_errors_values_keys():
    from test_node_rosmsgs import _estimate

    from flight_state_estimator.ros import cdr
    from flight_state_estimator.ros import messages as rosmsgs

    for include_states in (False, True):
        keys = [k for k, _ in rosmsgs.instrument_errors_values(_estimate(), include_states)]
        assert cdr._instrument_errors_names(include_states) == keys


def test_replay_with_imu_orientation_equals_one_at_a_time(tiny_bag, tmp_path):
    """use_imu_orientation through the decoded path: attitude from the IMU messages (a bad
    quaternion rejected, messages without orientation skipped) as push_message does it."""
    def edit(arrays):
        imu, att = arrays["imu"], arrays.pop("attitude")
        k = np.searchsorted(att["stamp_ns"], imu["stamp_ns"]).clip(0, len(att["stamp_ns"]) - 1)
        imu["values"][:, 0:4] = att["values"][k]
        imu["values"][:, 4] = 1e-4
        imu["values"][::7, 4] = -1.0  # no orientation in these
        imu["values"][5, 0:4] = [0.0, 0.0, 0.0, 2.0]  # not a unit quaternion
    bag = rewrite(tiny_bag, tmp_path / "ori", edit)
    params = {"use_imu_orientation": True}
    got = []
    s = replay.replay_bag(bag, tmp_path / "a", params, report=False, write_bag=False,
                          on_estimate=lambda e: got.append((e.t, e.z.copy())))
    rejected = dict(s["rejected_detail"]["attitude"])
    rejected.pop("gate", None)  # (the held attitude of this edit is gated now and then)
    assert rejected == {"imu_orientation_bad_quaternion": 1}
    p = resolve(None, params)
    want = []
    seq = Sequencer(FlightEstimator(p), p["reorder_window"],
                    on_estimate=lambda e: want.append((e.t, e.z.copy())))
    kinds = {v: k for k, v in bagio.BAG_TOPICS.items()}
    for topic, _typ, _ts, msg in bagio.iter_messages(bag):
        convert.push_message(seq, kinds[topic], msg, "flu", True)
    assert seq.stats.rejected["attitude"] == {"imu_orientation_bad_quaternion": 1}
    assert len(got) == len(want) > 0
    assert all(a[0] == b[0] and np.array_equal(a[1], b[1]) for a, b in zip(got, want, strict=True))


def test_fast_mcap_writing_is_rosbags_byte_for_byte(tmp_path):
    """bagwriter.write_mcap_messages writes the file rosbags' Writer.write writes, chunk
    boundaries (1 MiB), indexes and metadata included; time going back too."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from flight_state_estimator.replay import bagwriter

    rng = np.random.default_rng(2)
    sizes = rng.integers(50, 4000, size=3000)
    stamps = 1_700_000_000 * 10**9 + np.cumsum(rng.integers(0, 5_000_000, size=3000))
    stamps[2000:2100] -= 10**9  # a jump back
    payloads = [rng.bytes(int(n)) for n in sizes]
    defs = bagwriter.message_definitions()
    files = []
    for fast in (False, True):
        w = Writer(tmp_path / str(fast) / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
        w.open()
        conns = [w.add_connection(f"/t{i}", typ, msgdef=defs[typ][0], rihs01=defs[typ][1])
                 for i, typ in enumerate(bagwriter.OUTPUT_TOPICS.values())]
        msgs = [(conns[k % 3], int(t), p) for k, (t, p) in enumerate(zip(stamps, payloads,
                                                                          strict=True))]
        if fast:
            assert bagwriter.fast_mcap_ok(w)
            cuts = [0, 1, 700, 701, 1500, 2999, 3000]
            for a, b in itertools.pairwise(cuts):
                bagwriter.write_mcap_messages(w, msgs[a:b])
        else:
            for m in msgs:
                w.write(*m)
        w.close()
        files.append([(p.name, p.read_bytes()) for p in sorted((tmp_path / str(fast) /
                                                                "bag").iterdir())])
    assert files[0] == files[1]
    assert sum(len(b) for _, b in files[0]) > 3 * 2**20  # several chunks
