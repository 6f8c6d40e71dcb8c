"""mmsba.geometry at its edges: batches of any shape, inputs rounded just past ±1, exact boundaries,
error messages, and the helpers the interop readers use (wrap, wander angle). Written against the
mutation run (docs/testing.md): each test here kills mutants the round-trip tests let live."""

import numpy as np
import pytest

from mmsba.geometry.frames import MappingFrame, ProjectedCRS, ecef_from_enu_rotation
from mmsba.geometry.rigid import (
    Rigid3,
    body_from_cam_from_calibration,
    calibration_from_body_from_cam,
    calibration_jacobian,
)
from mmsba.geometry.rotations import (
    GIMBAL_LOCK_WARN_RAD,
    angle_between,
    exp_so3,
    log_so3,
    matrix_to_opk,
    matrix_to_quat_xyzw,
    matrix_to_rpy,
    mean_rotation,
    near_gimbal_lock,
    ned_velocity_from_wander,
    opk_cov_to_rotvec_cov,
    opk_rotvec_jacobian,
    opk_to_matrix,
    platform_heading_from_true,
    quat_xyzw_to_matrix,
    rot_x,
    rot_y,
    rot_z,
    rotvec_cov_to_opk_cov,
    rpy_to_matrix,
    skew,
    true_heading_from_wander,
    wrap_angle,
)

rng = np.random.default_rng(7)
#: a (2, 4) batch of angle triples: stacking on axis 1 instead of -1, or dropping the wrong axes, shows
SHAPE = (2, 4)
OPK = np.stack([rng.uniform(-3, 3, SHAPE), rng.uniform(-1.4, 1.4, SHAPE), rng.uniform(-3, 3, SHAPE)], axis=-1)


def _each(shape):
    return np.ndindex(*shape)


def test_elementary_rotations_take_batches_of_any_shape():
    a = rng.uniform(-3, 3, SHAPE)
    for f, axis in ((rot_x, 0), (rot_y, 1), (rot_z, 2)):
        R = f(a)
        assert R.shape == SHAPE + (3, 3)
        for ij in _each(SHAPE):
            np.testing.assert_allclose(R[ij], exp_so3(np.eye(3)[axis] * a[ij]), atol=1e-14)
    np.testing.assert_allclose(rot_x(1), rot_x(1.0))  # an integer angle is an angle in rad


def test_angle_conversions_on_2d_batches():
    R = opk_to_matrix(OPK[..., 0], OPK[..., 1], OPK[..., 2])
    assert R.shape == SHAPE + (3, 3)
    back = matrix_to_opk(R)
    assert back.shape == SHAPE + (3,)
    np.testing.assert_allclose(back, OPK, atol=1e-12)
    rpy = np.stack([OPK[..., 0], OPK[..., 1], OPK[..., 2]], axis=-1)
    Rb = rpy_to_matrix(rpy[..., 0], rpy[..., 1], rpy[..., 2])
    out = matrix_to_rpy(Rb)
    assert out.shape == SHAPE + (3,)
    np.testing.assert_allclose(out, rpy, atol=1e-12)
    q = matrix_to_quat_xyzw(R.reshape(-1, 3, 3))
    assert np.all(q[:, 3] >= 0) and q.shape == (8, 4)
    np.testing.assert_allclose(quat_xyzw_to_matrix(-q), R.reshape(-1, 3, 3), atol=1e-12)
    v = log_so3(R.reshape(-1, 3, 3))
    np.testing.assert_allclose(exp_so3(v), R.reshape(-1, 3, 3), atol=1e-12)


def test_quaternion_sign_is_fixed_per_row():
    R = np.stack([exp_so3([0.0, 0.0, 3.0]), exp_so3([0.0, 0.0, -3.0]), exp_so3([0.1, 0.0, 0.0])])
    q = matrix_to_quat_xyzw(R)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    np.testing.assert_allclose(quat_xyzw_to_matrix(q), R, atol=1e-14)
    # normalised first: a scaled quaternion is the same rotation
    np.testing.assert_allclose(quat_xyzw_to_matrix(3.0 * q[2]), R[2], atol=1e-14)


def test_rounding_just_past_plus_minus_one_gives_the_limit_not_nan():
    eps = 1e-12
    R = opk_to_matrix(0.3, np.pi / 2, 0.0)
    for sign in (1.0, -1.0):
        Rb = R.copy()
        Rb[0, 2] = sign * (1.0 + eps)
        assert matrix_to_opk(Rb)[1] == pytest.approx(sign * np.pi / 2)
        Rr = np.eye(3)
        Rr[2, 0] = -sign * (1.0 + eps)
        assert matrix_to_rpy(Rr)[1] == pytest.approx(sign * np.pi / 2)
    # two equal rotations whose trace rounds past 3, and two opposite ones past -1
    assert angle_between(np.eye(3) * (1 + eps), np.eye(3)) == 0.0
    flip = np.diag([1.0 + eps, -1.0 - eps, -1.0 - eps])
    assert angle_between(np.eye(3), flip) == pytest.approx(np.pi)


def test_skew_and_angle_between_on_batches():
    v = rng.normal(size=SHAPE + (3,))
    w = rng.normal(size=SHAPE + (3,))
    S = skew(v)
    assert S.shape == SHAPE + (3, 3)
    np.testing.assert_allclose((S @ w[..., None])[..., 0], np.cross(v, w), atol=1e-14)
    np.testing.assert_allclose(skew([1, 2, 3]) @ [4.0, 5.0, 6.0], np.cross([1, 2, 3], [4, 5, 6]))
    Ra = exp_so3(rng.normal(size=(5, 3)) * 0.5)
    d = rng.normal(size=(5, 3)) * 0.4
    Rb = Ra @ exp_so3(d)
    np.testing.assert_allclose(angle_between(Ra, Rb), np.linalg.norm(d, axis=1), atol=1e-12)


def test_weighted_mean_rotation():
    Rs = np.stack([exp_so3([0.0, 0.0, 0.1]), exp_so3([0.0, 0.0, 0.3])])
    np.testing.assert_allclose(log_so3(mean_rotation(Rs)), [0, 0, 0.2], atol=1e-12)
    m = mean_rotation(Rs, weights=[3.0, 1.0])
    assert log_so3(m)[2] == pytest.approx(0.15, abs=2e-3)


def test_wrap_angle_range_and_boundaries():
    a = np.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi, -1.5 * np.pi, 0.5, 2 * np.pi + 0.1, -0.1])
    want = np.array([np.pi, np.pi, np.pi, np.pi, 0.5 * np.pi, 0.5, 0.1, -0.1])
    np.testing.assert_allclose(wrap_angle(a), want, atol=1e-12)
    w = wrap_angle(rng.uniform(-50, 50, 1000))
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    assert wrap_angle(7).dtype == float


def test_wander_angle_heading_and_velocity_golden_values():
    # wander 0: the wander frame is north, west, up
    np.testing.assert_allclose(ned_velocity_from_wander(1.0, 2.0, 3.0, 0.0), [1.0, -2.0, -3.0], atol=1e-15)
    # wander 90 deg: the frame's x axis lies at azimuth -90 (west), y at azimuth 180 (south)
    np.testing.assert_allclose(ned_velocity_from_wander(1.0, 2.0, 3.0, np.pi / 2), [-2.0, -1.0, -3.0],
                               atol=1e-15)
    v = ned_velocity_from_wander(np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([0.0, 0.0]),
                                 np.array([0.3, 0.3]))
    assert v.shape == (2, 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0)
    assert true_heading_from_wander(0.5, 0.2) == pytest.approx(0.3)
    assert true_heading_from_wander(-3.0, 1.0) == pytest.approx(-4.0 + 2 * np.pi)
    assert platform_heading_from_true(0.3, 0.2) == pytest.approx(0.5)
    h = rng.uniform(-np.pi, np.pi, 50)
    wa = rng.uniform(-np.pi, np.pi, 50)
    np.testing.assert_allclose(true_heading_from_wander(platform_heading_from_true(h, wa), wa), h, atol=1e-12)


def test_rigid3_accepts_lists_and_maps_batches():
    T = Rigid3([[0, -1, 0], [1, 0, 0], [0, 0, 1]], [1, 2, 3])
    assert T.R.shape == (3, 3) and T.R.dtype == float and T.t.shape == (3,) and T.t.dtype == float
    assert Rigid3(np.eye(3).ravel(), [[0], [0], [1]]).t.shape == (3,)
    x = rng.normal(size=SHAPE + (3,))
    y = T.apply(x)
    assert y.shape == SHAPE + (3,)
    for ij in _each(SHAPE):
        np.testing.assert_allclose(y[ij], T.R @ x[ij] + T.t, atol=1e-14)
    np.testing.assert_allclose(T.apply([1, 0, 0]), [1.0, 3.0, 3.0])
    identity = Rigid3.identity()
    np.testing.assert_array_equal(identity.R, np.eye(3))
    np.testing.assert_array_equal(identity.t, np.zeros(3))
    np.testing.assert_allclose((T * identity).R, T.R)
    q = T.quat_xyzw
    back = Rigid3.from_quat_xyzw(q, [1, 2, 3])
    np.testing.assert_allclose(back.R, T.R, atol=1e-15)
    np.testing.assert_allclose(back.t, T.t)


def test_calibration_jacobian_is_the_analytic_one():
    """d(small body-frame rotation, lever) / d(lever, omega, phi, kappa): the rotation part is
    R_body_from_photo times the photo-axes OPK Jacobian (a right perturbation seen in the body frame)."""
    for opk in ([0.2, -0.7, 1.1], [np.pi / 2, 0.1, -2.0]):
        bfc = body_from_cam_from_calibration([0.1, -0.2, 0.3], *opk)
        J = calibration_jacobian(bfc)
        lever, opk_back = calibration_from_body_from_cam(bfc)
        R_bp = opk_to_matrix(*opk_back)
        np.testing.assert_allclose(J[3:, :3], np.eye(3), atol=1e-8)
        np.testing.assert_allclose(J[:3, :3], 0.0, atol=1e-8)
        np.testing.assert_allclose(J[3:, 3:], 0.0, atol=1e-8)
        np.testing.assert_allclose(J[:3, 3:], R_bp @ opk_rotvec_jacobian(opk_back, "photo"), atol=1e-7)


def test_rotation_precision_helpers_edges():
    with pytest.raises(ValueError, match="frame must be 'cam' or 'photo'"):
        opk_rotvec_jacobian([0.0, 0.0, 0.0], "body")
    J = opk_rotvec_jacobian(OPK, "photo")
    assert J.shape == SHAPE + (3, 3)
    np.testing.assert_array_equal(opk_rotvec_jacobian(OPK), opk_rotvec_jacobian(OPK, "cam"))  # the default
    Cb = np.broadcast_to(np.diag([1e-6, 4e-6, 9e-6]), SHAPE + (3, 3))
    back = rotvec_cov_to_opk_cov(OPK, opk_cov_to_rotvec_cov(OPK, Cb))  # batches of covariances
    np.testing.assert_allclose(back, Cb, atol=1e-17)
    C = np.diag([1e-6, 4e-6, 9e-6])
    np.testing.assert_allclose(opk_cov_to_rotvec_cov(OPK[0, 0], C, "photo"), J[0, 0] @ C @ J[0, 0].T)
    cam = opk_cov_to_rotvec_cov(OPK[0, 0], C)  # the default frame is the camera's
    np.testing.assert_allclose(cam, opk_cov_to_rotvec_cov(OPK[0, 0], C, "cam"))
    assert not np.allclose(cam, J[0, 0] @ C @ J[0, 0].T)
    np.testing.assert_allclose(rotvec_cov_to_opk_cov(OPK[0, 0], cam), C, atol=1e-18)
    np.testing.assert_allclose(rotvec_cov_to_opk_cov(OPK[0, 0], opk_cov_to_rotvec_cov(OPK[0, 0], C, "photo"),
                                                     "photo"), C, atol=1e-18)
    assert not near_gimbal_lock([0.0, GIMBAL_LOCK_WARN_RAD, 0.0])
    assert near_gimbal_lock([0.0, -np.nextafter(GIMBAL_LOCK_WARN_RAD, 2.0), 0.0])
    assert near_gimbal_lock([0.0, 1.5, 0.0], limit_rad=1.4) and not near_gimbal_lock([0.0, 1.3, 0.0], 1.4)
    assert near_gimbal_lock(OPK).shape == SHAPE


def test_frames_on_2d_batches_and_integer_input():
    frame = MappingFrame(24.0, 121.0, 50.0)
    enu = rng.normal(scale=300.0, size=SHAPE + (3,))
    geo = frame.geodetic_from_enu(enu)
    assert geo.shape == SHAPE + (3,) and geo.dtype == float
    back = frame.enu_from_geodetic(geo[..., 0], geo[..., 1], geo[..., 2])
    assert back.shape == SHAPE + (3,) and back.dtype == float
    np.testing.assert_allclose(back, enu, atol=1e-6)
    ecef = frame.ecef_from_enu(enu)
    assert ecef.shape == SHAPE + (3,)
    np.testing.assert_allclose(frame.enu_from_ecef(ecef), enu, atol=1e-6)
    np.testing.assert_allclose(frame.enu_from_geodetic(24, 121, 50), [0.0, 0.0, 0.0], atol=1e-9)
    R = ecef_from_enu_rotation(geo[..., 0], geo[..., 1])
    assert R.shape == SHAPE + (3, 3)
    np.testing.assert_allclose(ecef_from_enu_rotation(24, 121), ecef_from_enu_rotation(24.0, 121.0))
    rpy = np.stack([rng.uniform(-0.3, 0.3, SHAPE), rng.uniform(-0.3, 0.3, SHAPE), rng.uniform(-3, 3, SHAPE)], -1)
    Rwb = frame.world_from_body_rotation(geo[..., 0], geo[..., 1], rpy)
    assert Rwb.shape == SHAPE + (3, 3)
    np.testing.assert_allclose(frame.rpy_from_world_rotation(geo[..., 0], geo[..., 1], Rwb), rpy, atol=1e-12)


def test_projected_crs_name_batches_and_refusal():
    crs = ProjectedCRS(3826)
    assert "TWD97" in crs.name and crs.epsg == 3826
    frame = MappingFrame(24.0, 121.0, 50.0)
    enu = rng.normal(scale=300.0, size=SHAPE + (3,))
    xyh = crs.projected_from_enu(frame, enu)
    assert xyh.shape == SHAPE + (3,)
    np.testing.assert_allclose(crs.enu_from_projected(frame, xyh), enu, atol=1e-5)
    e, n = crs.projected_from_geodetic(np.array([24, 24]), np.array([121, 121]))
    lat, lon = crs.geodetic_from_projected(e, n)
    np.testing.assert_allclose(lat, 24.0, atol=1e-9)
    np.testing.assert_allclose(lon, 121.0, atol=1e-9)
    assert e[0] == pytest.approx(250000.0, abs=1e-3)  # TM2 zone 121: false easting 250 km on the meridian
    with pytest.raises(ValueError, match="EPSG:4326 is not a projected CRS"):
        ProjectedCRS(4326)


def test_quaternions_equal_scipy_in_every_branch_batched_and_one_by_one():
    """Shepperd's four branches (trace, then each diagonal element largest) against scipy's Rotation, for a
    batch, for single matrices, and for the half-turns about each axis where three branches meet."""
    from scipy.spatial.transform import Rotation

    Rs = np.concatenate([Rotation.random(400, random_state=4).as_matrix(),
                         np.stack([np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]),
                         exp_so3(np.array([[np.pi - 1e-6, 0, 0], [0, np.pi - 1e-6, 0], [0, 0, np.pi - 1e-6],
                                           [1e-9, -2e-9, 3e-9]]))])
    branch = np.argmax(np.stack([np.trace(Rs, axis1=1, axis2=2), Rs[:, 0, 0], Rs[:, 1, 1], Rs[:, 2, 2]], 1), 1)
    assert set(branch.tolist()) == {0, 1, 2, 3}
    ref = Rotation.from_matrix(Rs).as_quat()
    ref = np.where(ref[:, 3:4] < 0, -ref, ref)
    for q in (matrix_to_quat_xyzw(Rs), np.array([matrix_to_quat_xyzw(R) for R in Rs])):
        d = np.minimum(np.abs(q - ref).max(axis=1), np.abs(q + ref).max(axis=1))  # q ~ −q at qw = 0
        assert d.max() < 1e-12 and np.all(q[:, 3] >= 0)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(quat_xyzw_to_matrix(ref), Rotation.from_quat(ref).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(quat_xyzw_to_matrix(3.0 * ref[:5]), Rs[:5], atol=1e-12)  # normalised first
