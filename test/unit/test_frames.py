"""Tests of the frame conventions (REP-103 FLU/ENU <-> aerospace FRD/NED)."""

from __future__ import annotations

import numpy as np
import pytest

from flight_state_estimator.core import frames as fr

G0 = 9.80665
DEG = np.pi / 180.0


def rng() -> np.random.Generator:
    return np.random.default_rng(20240611)


def random_euler(n: int, gen: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    psi = gen.uniform(-np.pi, np.pi, n)
    theta = gen.uniform(-1.45, 1.45, n)  # stay away from gimbal lock
    phi = gen.uniform(-np.pi, np.pi, n)
    return psi, theta, phi


def random_rotation(gen: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(gen.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1.0
    return q


def random_cov(n: int, gen: np.random.Generator) -> np.ndarray:
    a = gen.normal(size=(n, n))
    return a @ a.T + 0.1 * np.eye(n)


# --- axis flips -------------------------------------------------------------


def test_level_imu_at_rest_specific_force():
    f_flu = np.array([0.0, 0.0, G0])
    np.testing.assert_array_equal(fr.flu_to_frd(f_flu), [0.0, 0.0, -G0])
    np.testing.assert_array_equal(fr.frd_to_flu(fr.flu_to_frd(f_flu)), f_flu)


def test_axis_flips_are_vectorized_and_exact():
    v = rng().normal(size=(7, 3))
    np.testing.assert_array_equal(fr.flu_to_frd(v)[:, 0], v[:, 0])
    np.testing.assert_array_equal(fr.flu_to_frd(v)[:, 1:], -v[:, 1:])
    np.testing.assert_array_equal(fr.enu_to_ned(v), np.stack([v[:, 1], v[:, 0], -v[:, 2]], 1))
    np.testing.assert_array_equal(fr.ned_to_enu(fr.enu_to_ned(v)), v)
    np.testing.assert_array_equal(fr.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])


# --- physical meaning of the angles ------------------------------------------


def test_nose_up_pitch_round_trip_and_points_up():
    theta = 10.0 * DEG
    q = fr.quat_enu_flu_from_euler(0.0, theta, 0.0)
    assert q.shape == (4,)
    psi2, theta2, phi2 = fr.euler_from_quat_enu_flu(q)
    assert isinstance(theta2, float)
    assert theta2 == pytest.approx(theta, abs=1e-12)
    assert psi2 == pytest.approx(0.0, abs=1e-12)
    assert phi2 == pytest.approx(0.0, abs=1e-12)
    nose_enu = fr.dcm_from_quat(q) @ np.array([1.0, 0.0, 0.0])
    assert nose_enu[2] > 0.0
    assert nose_enu[2] == pytest.approx(np.sin(theta), abs=1e-12)


def test_right_bank_lifts_left_wing():
    q = fr.quat_enu_flu_from_euler(0.0, 0.0, 30.0 * DEG)
    left_wing_enu = fr.dcm_from_quat(q) @ np.array([0.0, 1.0, 0.0])
    assert left_wing_enu[2] == pytest.approx(np.sin(30.0 * DEG), abs=1e-12)
    # And the FRD right wing points down in NED (positive down component).
    right_wing_ned = fr.dcm_from_euler(0.0, 0.0, 30.0 * DEG) @ np.array([0.0, 1.0, 0.0])
    assert right_wing_ned[2] > 0.0


def test_heading_east_is_enu_plus_x():
    q = fr.quat_enu_flu_from_euler(90.0 * DEG, 0.0, 0.0)
    nose_enu = fr.dcm_from_quat(q) @ np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(nose_enu, [1.0, 0.0, 0.0], atol=1e-12)
    # Heading north (psi = 0) is ENU +y, and REP-103 yaw is pi/2 - psi.
    nose_north = fr.dcm_from_quat(fr.quat_enu_flu_from_euler(0.0, 0.0, 0.0)) @ [1.0, 0.0, 0.0]
    np.testing.assert_allclose(nose_north, [0.0, 1.0, 0.0], atol=1e-12)


def test_identity_quaternion_is_facing_east_level():
    psi, theta, phi = fr.euler_from_quat_enu_flu([0.0, 0.0, 0.0, 1.0])
    assert psi == pytest.approx(np.pi / 2, abs=1e-12)
    assert theta == pytest.approx(0.0, abs=1e-12)
    assert phi == pytest.approx(0.0, abs=1e-12)


def test_level_imu_sees_gravity_up_in_any_attitude():
    # A specific-force reading at rest is -g expressed in body: in NED (0, 0, -g).
    gen = rng()
    psi, theta, phi = random_euler(20, gen)
    c_nb = fr.dcm_from_euler(psi, theta, phi)
    f_frd = np.einsum("nji,j->ni", c_nb, np.array([0.0, 0.0, -G0]))
    f_flu = fr.frd_to_flu(f_frd)
    c_enu_flu = fr.dcm_from_quat(fr.quat_enu_flu_from_euler(psi, theta, phi))
    f_enu = np.einsum("nij,nj->ni", c_enu_flu, f_flu)
    np.testing.assert_allclose(f_enu, np.tile([0.0, 0.0, G0], (20, 1)), atol=1e-12)


# --- round trips ------------------------------------------------------------


def test_euler_quat_euler_round_trip_vectorized():
    gen = rng()
    psi, theta, phi = random_euler(500, gen)
    q = fr.quat_enu_flu_from_euler(psi, theta, phi)
    assert q.shape == (500, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    assert np.all(q[:, 3] >= 0.0)
    psi2, theta2, phi2 = fr.euler_from_quat_enu_flu(q)
    assert psi2.shape == (500,)
    np.testing.assert_allclose(fr.wrap_angle(psi2 - psi), 0.0, atol=1e-12)
    np.testing.assert_allclose(theta2, theta, atol=1e-12)
    np.testing.assert_allclose(fr.wrap_angle(phi2 - phi), 0.0, atol=1e-12)
    # A scaled (unnormalized) quaternion gives the same angles.
    psi3, theta3, phi3 = fr.euler_from_quat_enu_flu(3.7 * q)
    np.testing.assert_allclose(theta3, theta, atol=1e-12)
    np.testing.assert_allclose(fr.wrap_angle(psi3 - psi), 0.0, atol=1e-12)
    np.testing.assert_allclose(fr.wrap_angle(phi3 - phi), 0.0, atol=1e-12)


def test_vectorized_matches_scalar():
    gen = rng()
    psi, theta, phi = random_euler(5, gen)
    q = fr.quat_enu_flu_from_euler(psi, theta, phi)
    for i in range(5):
        np.testing.assert_allclose(
            q[i], fr.quat_enu_flu_from_euler(psi[i], theta[i], phi[i]), atol=1e-15
        )


def test_dcm_quat_round_trip_all_shepperd_branches():
    gen = rng()
    mats = [random_rotation(gen) for _ in range(300)]
    # Rotations by pi about each axis exercise the x, y, z branches (trace = -1).
    mats += [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    mats.append(np.eye(3))
    c = np.array(mats)
    q = fr.quat_from_dcm(c)
    np.testing.assert_allclose(fr.dcm_from_quat(q), c, atol=1e-12)
    for m in mats[:10]:
        np.testing.assert_allclose(fr.dcm_from_quat(fr.quat_from_dcm(m)), m, atol=1e-12)


def test_quat_dcm_quat_round_trip_up_to_sign():
    gen = rng()
    q = gen.normal(size=(300, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q2 = fr.quat_from_dcm(fr.dcm_from_quat(q))
    dots = np.abs(np.sum(q * q2, axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)


def test_dcm_from_euler_is_a_rotation_and_matches_elementary_product():
    gen = rng()
    psi, theta, phi = random_euler(1, gen)
    c = fr.dcm_from_euler(psi[0], theta[0], phi[0])
    assert c.shape == (3, 3)

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    np.testing.assert_allclose(c, rz(psi[0]) @ ry(theta[0]) @ rx(phi[0]), atol=1e-14)
    np.testing.assert_allclose(c @ c.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(c) == pytest.approx(1.0, abs=1e-14)


def test_gimbal_lock_still_reproduces_dcm():
    for theta in (np.pi / 2, -np.pi / 2):
        c = fr.dcm_from_euler(0.4, theta, -0.3)
        psi2, theta2, phi2 = fr.euler_from_dcm(c)
        assert theta2 == pytest.approx(theta, abs=1e-7)
        np.testing.assert_allclose(fr.dcm_from_euler(psi2, theta2, phi2), c, atol=1e-7)


@pytest.mark.parametrize(
    "bad", [[0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 1.0], [0.0, np.inf, 0.0, 1.0], [1.0, 0.0, 0.0]]
)
def test_bad_quaternion_raises(bad):
    with pytest.raises(ValueError):
        fr.euler_from_quat_enu_flu(bad)


def test_bad_quaternion_in_a_batch_raises():
    q = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    q[2] = 0.0
    with pytest.raises(ValueError):
        fr.euler_from_quat_enu_flu(q)


# --- covariances ------------------------------------------------------------


def test_rotate_cov_round_trip_preserves_eigenvalues_and_symmetry():
    gen = rng()
    for _ in range(20):
        c = random_cov(3, gen)
        r = random_rotation(gen)
        c2 = fr.rotate_cov(c, r)
        np.testing.assert_array_equal(c2, c2.T)
        np.testing.assert_allclose(np.linalg.eigvalsh(c2), np.linalg.eigvalsh(c), atol=1e-12)
        np.testing.assert_allclose(fr.rotate_cov(c2, r.T), c, atol=1e-12)


def test_rotate_cov_matches_sample_covariance_of_rotated_vectors():
    gen = rng()
    c = random_cov(3, gen)
    r = random_rotation(gen)
    x = gen.multivariate_normal(np.zeros(3), c, size=200000)
    emp = np.cov((x @ r.T).T)
    np.testing.assert_allclose(fr.rotate_cov(c, r), emp, atol=0.05 * np.max(np.abs(c)))


def test_cov_flips_are_involutions_and_match_rotation():
    gen = rng()
    c3 = random_cov(3, gen)
    c6 = random_cov(6, gen)
    np.testing.assert_array_equal(fr.cov3_frd_to_flu(fr.cov3_flu_to_frd(c3)), c3)
    np.testing.assert_array_equal(fr.cov6_frd_to_flu(fr.cov6_flu_to_frd(c6)), c6)
    np.testing.assert_allclose(fr.cov3_flu_to_frd(c3), fr.rotate_cov(c3, fr.T_FB), atol=1e-14)
    blk = np.zeros((6, 6))
    blk[:3, :3] = fr.T_FB
    blk[3:, 3:] = fr.T_FB
    np.testing.assert_allclose(fr.cov6_flu_to_frd(c6), blk @ c6 @ blk.T, atol=1e-14)
    out = fr.cov6_flu_to_frd(c6)
    np.testing.assert_array_equal(out, out.T)
    np.testing.assert_allclose(np.linalg.eigvalsh(out), np.linalg.eigvalsh(c6), atol=1e-12)
    # Variances unchanged; the cross term between y and x changes sign.
    np.testing.assert_array_equal(np.diag(out), np.diag(c6))
    assert out[0, 1] == -c6[0, 1]
    assert out[1, 2] == c6[1, 2]


# --- angles -----------------------------------------------------------------


def test_wrap_angle_range_and_edges():
    assert fr.wrap_angle(np.pi) == pytest.approx(np.pi)
    assert fr.wrap_angle(-np.pi) == pytest.approx(np.pi)
    assert fr.wrap_angle(3 * np.pi) == pytest.approx(np.pi)
    assert fr.wrap_angle(0.5) == pytest.approx(0.5)
    assert fr.wrap_angle(-0.5) == pytest.approx(-0.5)
    assert fr.wrap_angle(2 * np.pi + 0.1) == pytest.approx(0.1)
    assert isinstance(fr.wrap_angle(1.0), float)
    a = rng().uniform(-50, 50, 10000)
    edges = [-1e-17, 1e-17, -np.pi, np.pi, np.nextafter(np.pi, 4.0), np.nextafter(-np.pi, -4.0)]
    w = fr.wrap_angle(np.concatenate([a, edges]))
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w[:10000]), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w[:10000]), np.sin(a), atol=1e-12)
