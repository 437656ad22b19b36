"""Real data: why the background relinearization's swap moves the ATTAS estimates.

Replays the ATTAS maneuvers (imported as in eval/attas_compare.py, installation set) three
ways and prints, at chosen times of the maneuver, the estimate and sigma of a few errors:

- ``single``: the single pass (``relinearize_after`` 0), what the live filter is before the
  swap;
- ``relin``: the background relinearization's pass (relinearized about the single pass's
  trajectory over its first ``relinearize_after`` s, an ordinary filter after that);
- ``live``: the default, the single pass up to the swap and the relinearized pass after it;

then which measurement kind moved the single pass's errors over a time window (the sum of
the updates' changes, per kind), the largest updates with their normalized innovations,
and the final estimates against the output-error fit (eval/results/attas_oem_reference.json,
variant ``full_h_alpha``) with the verdict and the swap's moves.

Candidate measurement updates (experiments, not the product): ``--second-order full``
replays with the h update of a Gaussian second-order filter (core/models/second_order.py:
1/2 tr(M P) added to the prediction and 1/2 tr(M P M P) to h's noise, M the Hessian of the
measured h over u, v, w, static_alpha); ``--second-order static`` with only its static
source cross terms (k P_ca and k^2 (P_cc P_aa + P_ca^2), c = static_alpha, a = alpha,
k = V^2 / (2 g0)); ``--consider FACTOR`` holds static_alpha back in the h update as a
consider state until alpha has varied (see consider_update).

    .venv/bin/python eval/attas_swap_diagnosis.py elv1 [--window 10 10.6]
        [--second-order full|static] [--consider 1] [-p relinearize_after=5 ...]
    .venv/bin/python eval/attas_swap_diagnosis.py elv1 --simulator 12 [--second-order full]
        # the second-order candidate (static unless full) on simulated flights

Prints only; docs/design/background_relinearization.md quotes its numbers.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "eval"))

from attas_compare import INSTALLATION, REFERENCE, bags  # noqa: E402

from flight_state_estimator.core import background_relinearize as bg  # noqa: E402
from flight_state_estimator.core.estimator import KIND_ORDER, FlightEstimator  # noqa: E402
from flight_state_estimator.core.filters.base import Filter, UpdateResult, as_noise  # noqa: E402
from flight_state_estimator.core.frames import euler_from_quat_enu_flu, flu_to_frd  # noqa: E402
from flight_state_estimator.core.models.second_order import h_second_order  # noqa: E402
from flight_state_estimator.core.names import (  # noqa: E402
    AUG_INDEX,
    AUG_NAMES,
    CH_H,
    G_STATIC,
    STATIC_ALPHA0,
)
from flight_state_estimator.core.sequencer import Sample, Sequencer  # noqa: E402
from flight_state_estimator.core.verdict import judge  # noqa: E402
from flight_state_estimator.params import schema as pr  # noqa: E402
from flight_state_estimator.ros import bagio  # noqa: E402

DEG = 180 / math.pi
SHOWN = ("bias_theta", "bias_alpha", "bias_ax", "static_alpha", "bias_V")
FINAL = ("bias_ax", "bias_ay", "bias_az", "bias_p", "bias_q", "bias_r", "bias_V",
         "bias_alpha", "bias_theta")
TIMES = (2.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 10.5, 12.0, 14.0, 15.0, 20.0, 24.9)


def factor(name: str) -> float:
    """deg and deg/s for the angle and rate biases, SI otherwise."""
    return DEG if name.startswith("bias_") and name[5:] in (
        "p", "q", "r", "alpha", "beta", "theta", "phi") else 1.0


def samples(bag: Path) -> list[Sample]:
    """The bag's inputs as the replay feeds them (FRD IMU, the attitude's Euler angles)."""
    arr = bagio.read_input_arrays(bag)
    im = arr["imu"]
    f, w = flu_to_frd(im["linear_acceleration"]), flu_to_frd(im["angular_velocity"])
    out = [Sample("imu", im["stamp_ns"][k] * 1e-9, tuple(np.r_[f[k], w[k]]))
           for k in range(len(im["stamp_ns"]))]
    out += [Sample("air_data", arr["air_data"]["stamp_ns"][k] * 1e-9, tuple(v))
            for k, v in enumerate(arr["air_data"]["vector"])]
    out += [Sample("altitude", arr["altitude"]["stamp_ns"][k] * 1e-9, (v[2],))
            for k, v in enumerate(arr["altitude"]["point"])]
    psi, th, ph = euler_from_quat_enu_flu(arr["attitude"]["quaternion"])
    out += [Sample("attitude", arr["attitude"]["stamp_ns"][k] * 1e-9, (th[k], ph[k], psi[k]))
            for k in range(len(th))]
    out.sort(key=lambda s: (s.stamp, KIND_ORDER[s.kind]))
    return out


def second_order_update(plain: Any, static_only: bool = False) -> Any:
    """Filter.update with the h channel's second-order terms (models/second_order.py): the
    full Hessian over (u, v, w, static_alpha), or ``static_only`` its static_alpha-alpha
    cross terms (k P_ca to the prediction, k^2 (P_cc P_aa + P_ca^2) to the variance)."""
    def update(self: Filter, y: np.ndarray, channels: np.ndarray, R: np.ndarray,
               gate_sigma: float | None = None, t: float | None = None) -> Any:
        ch = np.asarray(channels, np.intp)
        if ch.size and ch[0] == CH_H:
            mean, var = h_second_order(self.z, self.covariance(), static_only)
            R = np.array(as_noise(R, ch.size), float)
            R[0] += var
            y = np.array(y, float)
            y[0] -= mean
        return plain(self, y, channels, R, gate_sigma, t)
    return update


def consider_update(plain: Any, static_only: bool | None, factor: float,
                    sigma_c0: float) -> Any:
    """Filter.update whose h update holds static_alpha back as a consider (Schmidt) state
    until alpha has varied (an experiment; covariance filters only): the gain's
    static_alpha row scaled by s = min(1, sd / (factor * da)), sd the spread of the
    estimate's alpha over the h updates so far, da = sigma_h / (k sigma_c0) the spread at
    which static_alpha's signature k * da * sigma_c0 (its prior sigma) reaches h's noise;
    Joseph form with that gain. ``static_only``: the second-order terms as in
    second_order_update (None: none)."""
    spread: dict[int, list[float]] = {}

    def update(self: Filter, y: np.ndarray, channels: np.ndarray, R: np.ndarray,
               gate_sigma: float | None = None, t: float | None = None) -> Any:
        ch = np.asarray(channels, np.intp)
        if not (ch.size == 1 and ch[0] == CH_H):
            return plain(self, y, channels, R, gate_sigma, t)
        z, P = self.z, self.covariance()
        r = float(as_noise(R, 1)[0])
        y = np.array(y, float)
        if static_only is not None:
            mean, var = h_second_order(z, P, static_only)
            r, y[0] = r + var, y[0] - mean
        st = spread.setdefault(id(self), [0.0, 0.0, 0.0])  # Welford: n, mean, M2
        a = math.atan2(z[2], z[0])
        st[0] += 1.0
        d = a - st[1]
        st[1] += d / st[0]
        st[2] += d * (a - st[1])
        k = float(z[:3] @ z[:3]) / (2.0 * G_STATIC)
        s = min(1.0, math.sqrt(st[2] / st[0]) * k * sigma_c0 / (factor * math.sqrt(r)))
        nu, H = self.measurement.innovation(z, y, ch, t)
        H = np.asarray(H, float).reshape(1, -1)
        nu = np.asarray(nu, float).reshape(1)
        PHt = P @ H.T
        S = H @ PHt + r
        gate = self.gate_sigma if gate_sigma is None else float(gate_sigma)
        ok = np.array([nu[0] ** 2 <= gate * gate * S[0, 0]])
        if not ok[0]:
            self.counters["rejected_gate"] += 1
            return UpdateResult(ch, nu, S, math.nan, ok, False)
        K = PHt / S[0, 0]
        K[STATIC_ALPHA0] *= s
        IKH = np.eye(z.size) - K @ H
        self.reset(z + K[:, 0] * nu[0], IKH @ P @ IKH.T + r * (K @ K.T))
        self.counters["updates"] += 1
        return UpdateResult(ch, nu, S, float(nu[0] ** 2 / S[0, 0]), ok, True)
    return update


def run(bag_list: list[Path], over: dict[str, Any]) -> dict[str, Any]:
    """Replay with the installation and ``over``: the estimates, the relinearized pass's
    predicted states, the per-update changes, the estimator."""
    passes: list[list[tuple[float, np.ndarray, np.ndarray]]] = []
    plain_init = bg.BackgroundRelinearization.__init__

    def init(job: Any, live: Any, log: Any, recorder: Any, speed: int, make_pass: Any) -> None:
        plain_init(job, live, log, recorder, speed, make_pass)
        rec: list[tuple[float, np.ndarray, np.ndarray]] = []
        passes.append(rec)
        if job.pass3 is not None:
            p3 = job.pass3
            p3.on_predicted = lambda t, z: rec.append((t, z.copy(), p3.filter.sigma()))

    p = dict(pr.defaults(), **INSTALLATION, **over)
    est = FlightEstimator(p)
    rows: list[tuple[float, np.ndarray, np.ndarray]] = []
    moves: list[tuple[float, str, np.ndarray, np.ndarray]] = []
    last = {"z": None}

    def on_pred(t: float, z: np.ndarray) -> None:
        last["z"] = z.copy()

    def on_upd(t: float, kind: str, channels: np.ndarray, y: np.ndarray, res: Any) -> None:
        z = est.filter.z
        if last["z"] is not None:
            moves.append((t, kind, z - last["z"], res.innovation / np.sqrt(np.diagonal(res.S))))
        last["z"] = z

    est.on_predicted, est.on_update = on_pred, on_upd
    bg.BackgroundRelinearization.__init__ = init
    try:
        seq = Sequencer(est, p["reorder_window"],
                        on_estimate=lambda e: rows.append((e.t, e.z.copy(), e.sigma().copy())))
        for i, b in enumerate(bag_list):
            if i:
                seq.new_segment()
            for s in samples(b):
                seq.push(s)
        seq.flush()
    finally:
        bg.BackgroundRelinearization.__init__ = plain_init
    return {"est": est, "rows": rows, "passes": passes, "moves": moves}


def at(rows: list[tuple[float, np.ndarray, np.ndarray]], t: float) -> Any:
    ts = np.array([r[0] for r in rows])
    return rows[min(int(np.searchsorted(ts, t)), len(rows) - 1)]


def report_final(name: str, r: dict[str, Any], ref: dict[str, tuple[float, float]]) -> None:
    est, (_, z, sg) = r["est"], r["rows"][-1]
    verdict = judge(est.facts())
    cells = []
    for n in FINAL:
        i, k = AUG_INDEX[n], factor(n)
        f, fs = ref[n]
        d = (z[i] - f) / math.hypot(sg[i], fs)
        cells.append(f"{n} {z[i] * k:+.3g}±{sg[i] * k:.2g} ({d:+.1f})")
    worst = max(cells, key=lambda c: abs(float(c.rsplit("(", 1)[1].rstrip(")"))))
    print(f"{name}: verdict {verdict.status}; " + ", ".join(cells)
          + f"; worst vs fit: {worst.split()[0]} {worst.rsplit('(', 1)[1].rstrip(')')}")
    jumps = [f"{n} {j:.1f}" for _, n, j in est.counters.swap_jumps]
    print(f"   swap moved (combined sigma): {', '.join(jumps) or 'no swap'}; "
          f"gated: {dict(est.counters.rejected_gate) or 'none'}")


def simulator_check(flights: int, static_only: bool, duration: float = 180.0) -> None:
    """The candidate on seeded simulated flights (eval/study.py's disturbed_open_fixed_h,
    ekf): final per-error ANEES without and with it, and its RMSE over the plain one's."""
    import study  # eval/study.py: its cases and parameters

    from flight_state_estimator.core.names import ERROR_NAMES, N_STATE
    from flight_state_estimator.sim import analysis as an
    from flight_state_estimator.sim import sensors as sim

    plain = Filter.update
    variants = {"plain": plain, "second-order": second_order_update(plain, static_only)}
    err: dict[str, list[np.ndarray]] = {k: [] for k in variants}
    sig: dict[str, list[np.ndarray]] = {k: [] for k in variants}
    case = "disturbed_open_fixed_h"
    prm = dict(pr.defaults(), **study.CASE_PARAMS[case], filter="ekf")
    try:
        for seed in range(flights):
            res = sim.simulate_flight(study.case_config(case, seed, duration))
            smp = an.samples_from_simulation(res)
            for name, update in variants.items():
                Filter.update = update
                r = an.run_filter(res, prm, smp, record_every=1.0)
                err[name].append(r.err[-1][N_STATE:])
                sig[name].append(r.sigma[-1][N_STATE:])
    finally:
        Filter.update = plain
    e = {k: np.array(v) for k, v in err.items()}
    s = {k: np.array(v) for k, v in sig.items()}
    with np.errstate(divide="ignore", invalid="ignore"):
        anees = {k: np.nanmean((e[k] / np.where(s[k] > 0, s[k], np.nan)) ** 2, axis=0)
                 for k in e}
    rmse = {k: np.sqrt(np.mean(e[k] ** 2, axis=0)) for k in e}
    print(f"{flights} simulated {duration:.0f} s flights ({case}, ekf), final errors:")
    for i, n in enumerate(ERROR_NAMES):
        ratio = rmse["second-order"][i] / rmse["plain"][i] if rmse["plain"][i] > 0 else math.nan
        print(f"   {n}: ANEES {anees['plain'][i]:.2f} -> {anees['second-order'][i]:.2f}, "
              f"RMSE ratio {ratio:.3f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("case", choices=("elv1", "elv2", "both"))
    ap.add_argument("--window", nargs=2, type=float, default=(10.0, 10.6),
                    help="s after the start: attribute the single pass's moves in it")
    ap.add_argument("--second-order", choices=("static", "full"), default=None,
                    help="a candidate second-order h update (an experiment): the static "
                    "source's cross terms only, or the full Hessian")
    ap.add_argument("--consider", type=float, default=None, metavar="FACTOR",
                    help="a candidate: static_alpha a consider state in the h update until "
                    "alpha's spread reaches FACTOR times the one that makes it observable")
    ap.add_argument("-p", action="append", default=[], metavar="NAME=VALUE",
                    help="a parameter for every replay (e.g. relinearize_after=5)")
    ap.add_argument("--simulator", type=int, default=0, metavar="N",
                    help="instead: the candidate on N seeded simulated flights")
    a = ap.parse_args()
    if a.simulator:
        simulator_check(a.simulator, a.second_order != "full")
        return 0
    defaults = pr.defaults()
    over = {}
    for kv in a.p:
        name, value = kv.split("=", 1)
        kind = type(defaults[name])
        over[name] = value.lower() == "true" if kind is bool else kind(value)
    plain_update = Filter.update
    static_only = None if a.second_order is None else a.second_order == "static"
    if a.consider is not None:
        Filter.update = consider_update(plain_update, static_only, a.consider,
                                        float(defaults["prior_sigma.static_alpha"]))
    elif a.second_order:
        Filter.update = second_order_update(plain_update, a.second_order == "static")
    maneuvers = ["elv1", "elv2"] if a.case == "both" else [a.case]
    ref = next({k: (v["estimate"], v["sigma_coloured"]) for k, v in r["parameters"].items()}
               for r in json.loads(REFERENCE.read_text())["runs"]
               if r["variant"] == "full_h_alpha" and r["maneuvers"] == maneuvers)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            b = bags(Path(tmp))
            bag_list = [b[m] for m in maneuvers]
            live = run(bag_list, over)
            single = run(bag_list, {**over, "relinearize_after": 0.0})
    finally:
        Filter.update = plain_update
    t0 = live["rows"][0][0]
    relin = live["passes"][0] if live["passes"] else []
    print(f"{a.case}{f' ({a.second_order} second-order h update)' if a.second_order else ''}: "
          "t s after the start; value ± sigma (deg for the angle biases)")
    u_end = float(live["rows"][-1][1][0])
    for n in SHOWN:
        i, k = AUG_INDEX[n], factor(n)
        if n == "static_alpha":  # the fit's h_alpha (m/rad) over u^2 / (2 g0) at the end
            print(f"{n}: fit {ref['h_alpha'][0] * 2.0 * G_STATIC / u_end**2:+.4g} (its h_alpha"
                  " over u^2 / (2 g0) at the end)")
        else:
            print(f"{n}: fit {ref[n][0] * k:+.4g}")
        for tt in TIMES:
            s = at(single["rows"], t0 + tt)
            line = f"   t {tt:5.1f}  single {s[1][i] * k:+.4g}±{s[2][i] * k:.2g}"
            if relin and relin[-1][0] >= t0 + tt:
                q = at(relin, t0 + tt)
                d = (s[1][i] - q[1][i]) / math.hypot(s[2][i], q[2][i])
                line += f"  relin {q[1][i] * k:+.4g}±{q[2][i] * k:.2g} (single-relin {d:+.1f})"
            lv = at(live["rows"], t0 + tt)
            print(line + f"  live {lv[1][i] * k:+.4g}±{lv[2][i] * k:.2g}")
    lo, hi = a.window
    tot: dict[str, np.ndarray] = {}
    inside = [m for m in single["moves"] if lo <= m[0] - t0 <= hi]
    for _, kind, dz, _ in inside:
        tot[kind] = tot.get(kind, 0.0) + dz
    print(f"single pass, {lo}-{hi} s: moves by the updates of each kind")
    for kind, dz in tot.items():
        print(f"   {kind}: " + ", ".join(f"{n} {dz[AUG_INDEX[n]] * factor(n):+.3g}"
                                          for n in SHOWN))
    ia = AUG_INDEX["bias_alpha"]
    print("   largest bias_alpha moves: " + "; ".join(
        f"{t - t0:.2f} s {kind} {dz[ia] * DEG:+.3f} deg (nu/sqrt(S) "
        + " ".join(f"{x:+.1f}" for x in e) + ")"
        for t, kind, dz, e in sorted(inside, key=lambda m: -abs(m[2][ia]))[:5]))
    report_final("default", live, ref)
    report_final("single pass", single, ref)
    assert len(AUG_NAMES) == len(live["rows"][-1][1])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
