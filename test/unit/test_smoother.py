"""The RTS smoother (core/smoother.py) on a linear-Gaussian system, where it is exact: the
batch least-squares solution over every state of the record, through measurements between
the rows, a fixed element and a restart that carries the errors on."""

from __future__ import annotations

import numpy as np
import pytest

from flight_state_estimator.core.filters import make_filter
from flight_state_estimator.core.filters.linear import LinearMeasurement, LinearProcess
from flight_state_estimator.core.smoother import (
    JOINT_FILTERS,
    RtsRecorder,
    backward,
    gain,
    plain_prediction,
)

NX, NB = 2, 2  # z = [x (2); b (2)], b constant, b[1] fixed
N = NX + NB


class Case:
    """A seeded linear system and a record: per step a time update, sometimes a
    measurement halfway (not a row), then a time update and a measurement, then a row;
    one restart of x in the middle (b carried on)."""

    def __init__(self, seed: int, steps: int = 24, restart_at: int | None = 12) -> None:
        rng = np.random.default_rng(seed)
        A = np.eye(N)
        Qo, _ = np.linalg.qr(rng.standard_normal((NX, NX)))
        A[:NX, :NX] = 0.95 * Qo
        A[:NX, NX:] = 0.2 * rng.standard_normal((NX, NB))
        self.A = A
        self.Bu = np.vstack([rng.standard_normal((NX, 1)), np.zeros((NB, 1))])
        G = np.zeros((N, NX))
        G[:NX] = 0.2 * rng.standard_normal((NX, NX)) + 0.2 * np.eye(NX)
        self.Gamma, self.q = G, np.array([1.0, 0.5])
        self.Qx = (G[:NX] * self.q) @ G[:NX].T
        self.H = np.hstack([rng.standard_normal((3, NX)), rng.standard_normal((3, NB))])
        self.R = np.array([0.3, 0.2, 0.5]) ** 2
        self.z0 = np.array([1.0, -1.0, 0.3, 0.7])
        self.P0 = np.diag([0.5, 0.5, 0.4, 0.4]) ** 2
        self.b_fixed = self.z0[NX + 1]
        self.x0_restart = np.array([0.5, 0.2])  # the restart's guess of x and its variances
        self.P0_restart = np.diag([0.6, 0.6]) ** 2
        # the truth and the events
        b = np.array([0.1, self.b_fixed])
        x = self.z0[:NX] + rng.standard_normal(NX) * 0.5
        self.events: list[tuple] = []
        for k in range(steps):
            if restart_at is not None and k == restart_at:
                x = self.x0_restart + rng.standard_normal(NX) * 0.6
                self.events.append(("restart",))
            for half in (0, 1):
                u = rng.standard_normal(1)
                x = A[:NX, :NX] @ x + A[:NX, NX:] @ b + self.Bu[:NX] @ u \
                    + G[:NX] @ (np.sqrt(self.q) * rng.standard_normal(NX))
                self.events.append(("p", u))
                if half == 1 or k % 3 == 0:
                    y = self.H @ np.concatenate([x, b]) + np.sqrt(self.R) * rng.standard_normal(3)
                    self.events.append(("y", y))
            self.events.append(("row",))

    # ------------------------------------------------------------------ the smoother
    def smooth(self, storage: str = "float64", scale_A: float = 1.0,
               restore_at: int | None = None, filter_name: str = "ekf",
               plain: bool = True, ram_bytes: float = np.inf,
               ) -> tuple[np.ndarray, np.ndarray, list, RtsRecorder]:
        """(smoothed z per row, smoothed P per row, the filter's (z, P) per row, recorder);
        a joint filter as SmoothingEstimator takes it (its plain prediction recorded; not
        with ``plain`` False: its own, the negative control)."""
        f = make_filter(filter_name, self.z0, self.P0, LinearProcess(
            self.A, self.Bu, self.Gamma, self.q), LinearMeasurement(self.H), NX,
            gate_sigma=None)
        f.set_fixed(NX + 1, True)
        rec = RtsRecorder(N, np.dtype(storage), ram_bytes)
        filt = []
        events = list(self.events)
        i, saved = 0, None
        while i < len(events):
            ev = events[i]
            if restore_at is not None and i == restore_at and saved is None:
                saved = (i, rec.checkpoint(), f.snapshot(), list(filt))
            if ev[0] == "p":
                z0, P0 = f.z, f.covariance()
                rec.before_predict(z0, P0)
                assert f.predict(ev[1], 1.0)
                step = f.process.propagate(z0, ev[1], 1.0)
                A = step[1] * scale_A
                if filter_name in JOINT_FILTERS and plain:
                    rec.after_predict(A, *plain_prediction(z0, P0, step, f.fixed), f.fixed)
                else:
                    rec.after_predict(A, f.z, f.covariance(), f.fixed)
            elif ev[0] == "y":
                assert f.update(ev[1], np.arange(3), self.R).applied
            elif ev[0] in ("restart", "cut"):
                if ev[0] == "restart":
                    rec.restart(f.z, f.covariance(), np.arange(NX, N))
                else:  # the chain cut, the filter as at a restart
                    rec.cut()
                P = f.covariance()
                P0 = np.zeros((N, N))
                P0[:NX, :NX] = self.P0_restart
                P0[NX:, NX:] = P[NX:, NX:]
                f.reset(np.concatenate([self.x0_restart, f.z[NX:]]), P0)
            else:
                rec.row(f.z, f.covariance())
                filt.append((f.z, f.covariance()))
            i += 1
            if saved is not None and i == len(events) and saved[0] >= 0:
                # go back and do the second half again (a re-sequencing)
                i, cp, snap, filt = saved
                rec.restore(cp)
                f.restore(snap)
                saved = (-1, None, None, None)
        rec.finish()
        sm = backward(rec.store, np.arange(rec.store.rows))
        return sm.z, np.array([sm.cov[r] for r in range(rec.store.rows)]), filt, rec

    # ------------------------------------------------------------------ the batch solution
    def batch(self) -> tuple[np.ndarray, np.ndarray]:
        """Weighted least squares over every state (x at each time update's end, the
        free b once), the fixed b known: mean and covariance of z at each row."""
        nodes: list[int] = []  # per event: the node index of the state after it
        rows, seg_start = [], [0]
        n_nodes = 1
        for ev in self.events:
            if ev[0] == "p":
                n_nodes += 1
            elif ev[0] == "restart":
                seg_start.append(n_nodes)
                n_nodes += 1
            elif ev[0] == "row":
                rows.append(n_nodes - 1)
            nodes.append(n_nodes - 1)
        nv = NX * n_nodes + 1  # x per node, the free b
        ib = NX * n_nodes
        Lam = np.zeros((nv, nv))
        eta = np.zeros(nv)

        def add(J: np.ndarray, r0: np.ndarray, W: np.ndarray) -> None:
            """A residual r0 - J v with information W."""
            nonlocal Lam, eta
            Lam += J.T @ W @ J
            eta += J.T @ W @ r0

        def xsel(node: int) -> np.ndarray:
            J = np.zeros((NX, nv))
            J[:, NX * node : NX * node + NX] = np.eye(NX)
            return J

        bfix = self.b_fixed
        # the prior of x_0 and b (P0 diagonal: independent)
        add(xsel(0), self.z0[:NX], np.linalg.inv(self.P0[:NX, :NX]))
        Jb = np.zeros((1, nv))
        Jb[0, ib] = 1.0
        add(Jb, self.z0[NX : NX + 1], np.array([[1.0 / self.P0[NX, NX]]]))
        node = 0
        Wq = np.linalg.inv(self.Qx)
        for ev in self.events:
            if ev[0] == "p":
                J = xsel(node + 1) - self.A[:NX, :NX] @ xsel(node)
                J[:, ib] -= self.A[:NX, NX]
                r0 = self.Bu[:NX] @ ev[1] + self.A[:NX, NX + 1] * bfix
                add(J, r0, Wq)
                node += 1
            elif ev[0] == "restart":
                node += 1
                add(xsel(node), self.x0_restart, np.linalg.inv(self.P0_restart))
            elif ev[0] == "y":
                J = self.H[:, :NX] @ xsel(node)
                J[:, ib] += self.H[:, NX]
                add(J, ev[1] - self.H[:, NX + 1] * bfix, np.diag(1.0 / self.R))
        v = np.linalg.solve(Lam, eta)
        C = np.linalg.solve(Lam, np.eye(nv))  # the covariance of the whole solution
        Z, P = [], []
        for r in rows:
            sel = np.zeros((N, nv))
            sel[:NX] = xsel(r)
            sel[NX, ib] = 1.0  # b[1] fixed: zero rows
            z = sel @ v
            z[NX + 1] = bfix
            Z.append(z)
            P.append(sel @ C @ sel.T)
        return np.array(Z), np.array(P)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_rts_equals_batch_least_squares(seed: int) -> None:
    case = Case(seed)
    z, P, filt, rec = case.smooth()
    zb, Pb = case.batch()
    assert z.shape == zb.shape and rec.links == 1 and rec.fallbacks == 0
    np.testing.assert_allclose(z, zb, rtol=0, atol=1e-8)
    np.testing.assert_allclose(P, Pb, rtol=0, atol=1e-8)
    np.testing.assert_allclose(P, np.transpose(P, (0, 2, 1)), rtol=0, atol=0)
    # the last row is the filter's own estimate
    np.testing.assert_array_equal(z[-1], filt[-1][0])
    # the fixed element stays at its value with no variance
    assert np.all(z[:, NX + 1] == case.b_fixed) and np.all(P[:, NX + 1, :] == 0.0)


def test_negative_controls() -> None:
    """The comparison can fail: the filter's (causal) answer is not the batch one, nor is
    a smoother with a wrong transition, nor one whose restart is not linked."""
    case = Case(4)
    zb, Pb = case.batch()
    _, _, filt, _ = case.smooth()
    zf = np.array([z for z, _ in filt])
    assert np.abs(zf[:-1] - zb[:-1]).max() > 1e-2
    z_wrong, _, _, _ = case.smooth(scale_A=1.01)
    assert np.abs(z_wrong - zb).max() > 1e-4
    # a restart without the link: the first maneuver's b is not the batch one
    case.events = [("cut",) if e[0] == "restart" else e for e in case.events]
    z_cut, _, _, rec = case.smooth()
    assert rec.links == 0 and rec.cuts == 1
    assert np.abs(z_cut[:, NX] - zb[:, NX]).max() > 1e-3


def test_float32_storage_close_to_float64() -> None:
    case = Case(5, steps=60)
    z64, P64, _, rec64 = case.smooth("float64")
    z32, P32, _, rec32 = case.smooth("float32")
    assert rec32.store.nbytes < rec64.store.nbytes
    # the last row is the filter's own estimate, exactly, in either storage
    np.testing.assert_array_equal(z32[-1], z64[-1])
    np.testing.assert_array_equal(P32[-1], P64[-1])
    np.testing.assert_allclose(z32, z64, rtol=0, atol=1e-5)
    np.testing.assert_allclose(P32, P64, rtol=0, atol=1e-5)


def test_rows_in_a_temporary_file_are_the_same() -> None:
    """Beyond the memory budget the kernels go to a temporary file: the
    same answer, bit for bit, with and across a restore."""
    case = Case(8, steps=1200)  # 5 chunks: the restore reads a written one back
    z, P, _, rec = case.smooth()
    z2, P2, _, rec2 = case.smooth(ram_bytes=1.0, restore_at=len(case.events) // 2)
    assert rec.store.file_bytes == 0 and rec2.store.file_bytes > 0
    assert rec2.store.ram_bytes < 0.5 * rec.store.nbytes  # the last two chunks
    assert rec2.store.nbytes == rec.store.nbytes
    np.testing.assert_array_equal(z2, z)
    np.testing.assert_array_equal(P2, P)
    rec2.store.close()
    assert rec2.store.rows == 0 and rec2.store.file_bytes == 0


def test_checkpoint_restore_redoes_exactly() -> None:
    case = Case(6)
    z, P, _, _ = case.smooth()
    z2, P2, _, rec = case.smooth(restore_at=len(case.events) // 3)
    assert rec.store.rows == z.shape[0]
    np.testing.assert_array_equal(z2, z)
    np.testing.assert_array_equal(P2, P)


def test_non_positive_definite_prediction_falls_back() -> None:
    """A prediction covariance with variances but no Cholesky factor: no gain, the row
    keeps its own value, counted."""
    rec = RtsRecorder(2, np.dtype("float64"), np.inf)
    z0, P0 = np.array([1.0, 2.0]), np.eye(2)
    rec.row(z0, P0)
    bad = np.array([[1.0, 2.0], [2.0, 1.0]])  # diagonal positive, indefinite
    rec.before_predict(z0, P0)
    rec.after_predict(np.eye(2), np.array([1.5, 2.5]), bad, np.zeros(2, bool))
    rec.row(np.array([1.5, 2.5]), bad)
    rec.finish()
    assert rec.fallbacks == 1
    sm = backward(rec.store)
    np.testing.assert_array_equal(sm.z[0], z0)
    np.testing.assert_array_equal(sm.var[0], np.diagonal(P0))
    assert gain(np.eye(2), bad) is None
    # a fixed element (zero variance) is left out of the solve, not a failure
    G = gain(np.eye(2), np.diag([2.0, 0.0]))
    assert G is not None
    np.testing.assert_allclose(G, np.diag([0.5, 0.0]), rtol=0, atol=1e-15)


@pytest.mark.parametrize("name", JOINT_FILTERS)
def test_joint_filters_smoothed_consistently(name: str) -> None:
    """The joint filters' time update also corrects b: not exact, but the smoothed
    covariances stay positive semi-definite, the last row is the filter's, and the
    smoothed means are closer to the exact (batch) answer than the filter's."""
    case = Case(7, steps=40)
    zb, _ = case.batch()
    z, P, filt, rec = case.smooth(filter_name=name)
    assert rec.fallbacks == 0
    assert np.linalg.eigvalsh(P).min() > -1e-12
    np.testing.assert_array_equal(z[-1], filt[-1][0])
    zf = np.array([zz for zz, _ in filt])
    assert np.sqrt(np.mean((z - zb) ** 2)) < 0.5 * np.sqrt(np.mean((zf - zb) ** 2))
    # negative control: the joint filter's own prediction taken as the plain one gives
    # covariances that are not positive semi-definite
    _, P_naive, _, _ = case.smooth(filter_name=name, plain=False)
    assert np.linalg.eigvalsh(P_naive).min() < -1e-4
