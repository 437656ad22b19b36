"""Time predict and a 6-channel update of the filters (n = 24), against filterpy's EKF.

    .venv/bin/python bench/bench_filters.py [--steps 10000] [--seed 0] [--models linear,aircraft]

Models: a random linear n = 24 model (6 states + 18 parameters, 24 noise inputs,
6 outputs of which every one carries a bias) and, if
``flight_state_estimator.models.aircraft`` is importable, the aircraft model of
the paper (AircraftModel + AircraftOutputs). Every step is one predict (timed)
followed by one 6-channel update (timed), so the joint filters always have a
pending measurement in predict (their worst case). filterpy's
``ExtendedKalmanFilter`` does the same arithmetic on the same model: its
``predict_x`` override takes the model's z_next, F = A and Q = Gamma diag(q)
Gamma^T are set each step (inside the timed region), then ``predict()`` and
``update(y, HJacobian, Hx, R, residual=...)``. All filters are run interleaved,
step by step (same inputs, same noise), so they see the same machine load.
Prints a markdown table (median and p99 in microseconds, ratio of median
predict + update vs filterpy).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from flight_state_estimator.core import jit
from flight_state_estimator.core.filters import make_filter
from flight_state_estimator.core.filters.linear import LinearMeasurement, LinearProcess

WARMUP = 200  # steps excluded from the statistics (JIT compilation, caches)


def linear_model(seed: int):
    """Random n=24 model: (process, measurement, z0, P0, n_state, R, u_fn)."""
    rng = np.random.default_rng(seed)
    nx, nb, m = 6, 18, 6
    n = nx + nb
    Q, _ = np.linalg.qr(rng.standard_normal((nx, nx)))
    A = np.eye(n)
    A[:nx, :nx] = 0.99 * Q
    A[:nx, nx:] = 0.01 * rng.standard_normal((nx, nb))
    B = np.zeros((n, 6))
    B[:nx] = 0.01 * rng.standard_normal((nx, 6))
    Gamma = np.zeros((n, 24))
    Gamma[:nx, :6] = 0.01 * rng.standard_normal((nx, 6))
    Gamma[nx:, 6:] = np.eye(nb)
    q = np.r_[np.full(6, 1e-2), np.full(nb, 1e-10)]
    H = np.zeros((m, n))
    H[:, :nx] = rng.standard_normal((m, nx))
    H[:, n - m :] = np.eye(m)
    R = np.full(m, 1e-2)
    return (
        LinearProcess(A, B, Gamma, q),
        LinearMeasurement(H),
        np.zeros(n),
        np.eye(n),
        nx,
        R,
        lambda k: np.sin(0.01 * k + np.arange(6)),
    )


def aircraft_model():
    """The paper's aircraft model, if available (else None)."""
    try:
        from flight_state_estimator.core.models.aircraft import AircraftModel, AircraftOutputs
    except ImportError:
        return None
    model = AircraftModel(
        9.80665,
        input_noise=np.r_[np.full(3, 0.05), np.full(3, 0.002)],
        process_noise=np.full(6, 0.01),
        error_random_walk=np.full(18, 1e-5),
    )
    z0 = np.zeros(24)
    z0[:6] = (60.0, 0.5, 3.0, 0.05, 0.02, 1000.0)
    P0 = np.diag(np.r_[np.full(3, 1.0), np.full(2, 0.01), 25.0, np.full(18, 1e-2)])
    R = np.r_[4.0, 0.25, np.full(4, 1e-5)]

    def u_fn(k: int) -> np.ndarray:
        s = np.sin(0.01 * k)
        return np.array([0.5, 0.1 * s, -9.8, 0.02 * s, 0.01, 0.01 * s])

    return model, AircraftOutputs(), z0, P0, 6, R, u_fn


class FilterpyRunner:
    """filterpy ExtendedKalmanFilter driven with the same model arithmetic."""

    def __init__(self, process, measurement, z0, P0, n_state) -> None:
        from filterpy.kalman import ExtendedKalmanFilter

        proc = process
        meas = measurement
        ch = np.arange(6)

        class _EKF(ExtendedKalmanFilter):
            z_next: np.ndarray

            def predict_x(self, u=0):
                self.x = self.z_next

        self.f = _EKF(dim_x=z0.size, dim_z=6)
        self.f.x = z0.copy()
        self.f.P = P0.copy()
        self.proc = proc
        self.ch = ch
        self.hjac = lambda x: meas.predict(x, ch)[1]
        self.hx = lambda x: meas.predict(x, ch)[0]
        self.res = lambda y, yp: meas.residual(y, yp, ch)
        self.name = "filterpy EKF"

    def predict(self, u, dt) -> bool:
        f = self.f
        z_next, A, Gamma, q = self.proc.propagate(f.x.copy(), u, dt)
        f.z_next = z_next
        f.F = A
        f.Q = (Gamma * q) @ Gamma.T
        f.predict()
        return True

    def update(self, y, channels, R):
        self.f.update(y, self.hjac, self.hx, R=np.diag(R), residual=self.res)

    @property
    def z(self) -> np.ndarray:
        return self.f.x


class _UDPath:
    """Runs a filter with jit.USE_NUMBA set to a given value (restored afterwards)."""

    def __init__(self, f, use_numba: bool) -> None:
        self.f = f
        self.use_numba = use_numba

    def _with(self, fn, *args):
        old = jit.USE_NUMBA
        jit.USE_NUMBA = self.use_numba
        try:
            return fn(*args)
        finally:
            jit.USE_NUMBA = old

    def predict(self, u, dt):
        return self._with(self.f.predict, u, dt)

    def update(self, y, channels, R):
        return self._with(self.f.update, y, channels, R)

    @property
    def z(self):
        return self.f.z


def run_interleaved(runners: list, model, steps: int, seed: int, clock=time.perf_counter):
    """Per-step times (s) of predict and update for each runner, interleaved step by
    step so that all runners see the same machine load; each runner gets the same
    input and noise sequence."""
    _, meas, _, _, _, R, u_fn = model
    rngs = [np.random.default_rng(seed) for _ in runners]
    ch = np.arange(6)
    sr = np.sqrt(R)
    k_r = len(runners)
    tp = np.empty((k_r, steps))
    tu = np.empty((k_r, steps))
    dt = 0.005
    for k in range(steps):
        u = u_fn(k)
        for i, runner in enumerate(runners):
            t0 = clock()
            runner.predict(u, dt)
            t1 = clock()
            y = meas.predict(runner.z, ch)[0] + sr * rngs[i].standard_normal(6)
            t2 = clock()
            runner.update(y, ch, R)
            t3 = clock()
            tp[i, k] = t1 - t0
            tu[i, k] = t3 - t2
    return [(tp[i, WARMUP:], tu[i, WARMUP:]) for i in range(k_r)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--models", default="linear,aircraft", help="comma list: linear,aircraft")
    ap.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="wall: perf_counter; cpu: this thread's CPU time (less sensitive to other load)",
    )
    args = ap.parse_args(argv)
    clock = time.perf_counter if args.clock == "wall" else time.thread_time
    steps = args.steps + WARMUP

    models = {}
    for name in args.models.split(","):
        if name == "linear":
            models["linear n=24"] = linear_model(args.seed)
        elif name == "aircraft":
            m = aircraft_model()
            if m is None:
                print("(flight_state_estimator.models.aircraft not available; skipped)")
            else:
                models["aircraft n=24"] = m
        else:
            ap.error(f"unknown model {name!r}")

    variants = [("ekf", None), ("joint", None), ("joint_ud", False)]
    if jit.HAVE_NUMBA:
        variants.append(("joint_ud", True))

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}, numpy {np.__version__}, numba "
        f"{'available' if jit.HAVE_NUMBA else 'not installed'}; {args.steps} steps after "
        f"{WARMUP} warm-up; times in microseconds ({args.clock} clock); "
        f"load average {os.getloadavg()[0]:.2f}\n"
    )
    print(
        "| model | filter | predict median | predict p99 | update (6 ch) median | "
        "update p99 | predict+update median | vs filterpy |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for mname, model in models.items():
        process, meas, z0, P0, nx, _, _ = model
        runners: list = [FilterpyRunner(process, meas, z0, P0, nx)]
        labels = ["filterpy EKF"]
        for fname, use_numba in variants:
            f = make_filter(fname, z0, P0, process, meas, nx, gate_sigma=np.inf)
            if use_numba is None:
                runners.append(f)
                labels.append(fname)
            else:
                runners.append(_UDPath(f, use_numba))
                labels.append(fname + (" (numba)" if use_numba else " (numpy)"))
        results = run_interleaved(runners, model, steps, args.seed, clock)
        base = float(np.median(results[0][0] + results[0][1]))
        us = 1e6
        for label, runner, (tp, tu) in zip(labels, runners, results, strict=True):
            f = getattr(runner, "f", runner)
            refused = getattr(f, "counters", {}).get("refused_nonfinite", 0)
            if refused:
                label += f" [{refused} refused]"
            tot = float(np.median(tp + tu))
            print(
                f"| {mname} | {label} | {np.median(tp) * us:.1f} | "
                f"{np.percentile(tp, 99) * us:.1f} | {np.median(tu) * us:.1f} | "
                f"{np.percentile(tu, 99) * us:.1f} | {tot * us:.1f} | {tot / base:.2f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
