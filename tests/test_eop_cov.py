"""EOP covariances across the file boundary: eop.csv's 6×6 columns, eop_cov.npz's joint covariance
between images (against the dense inverse of the adjustment's normal matrix), and the two-step using
both (against the closed form of a stationary rig, where the GLS mean is the plain average)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from mmsba.calibration.two_step import two_step
from mmsba.geometry.rigid import Rigid3, body_from_cam_from_calibration, world_from_cam_from_eop
from mmsba.geometry.rotations import log_so3
from mmsba.io.eop import COVS, EOPTable, read_eop, write_eop
from mmsba.io.eop_cov import EOPJointCovariance, check_against_eop, read_eop_cov, write_eop_cov
from mmsba.io.errors import InputError
from mmsba.io.images import Images
from mmsba.io.trajectory import TrajectoryTable
from mmsba.sim.field import ORIGIN
from mmsba.trajectory import Trajectory

HEAD = ("image_id,X,Y,Z,omega,phi,kappa,sigma_X,sigma_Y,sigma_Z,sigma_omega,sigma_phi,sigma_kappa,"
        + ",".join(COVS) + "\n")


def _cov6(rng: np.random.Generator) -> np.ndarray:
    """A 6×6 covariance (m, rad) with a strong position–attitude correlation, like a terrestrial resection."""
    s = np.array([0.004, 0.003, 0.005, 2e-4, 1.5e-4, 1e-4])
    R = np.eye(6)
    R[0, 4] = R[4, 0] = 0.95  # X with phi
    R[1, 3] = R[3, 1] = -0.9  # Y with omega
    A = rng.normal(size=(6, 6)) * 0.05
    C = np.outer(s, s) * R + np.outer(s, s) * (A @ A.T) * 0.1
    return 0.5 * (C + C.T)


def _write(tmp_path, name: str, text: str):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_eop_covariance_columns_round_trip_and_old_files_still_read(tmp_path):
    rng = np.random.default_rng(4)
    cov = np.stack([_cov6(rng) for _ in range(3)])
    cov[2] = 0.0  # an image held fixed by a minimal datum
    e = EOPTable(["a", "b", "c"], rng.normal(size=(3, 3)) * 10, np.radians([[10, -20, 30], [0, 89, -179], [1, 2, 3]]),
                 cov=cov)
    write_eop(tmp_path / "eop.csv", e)
    back = read_eop(tmp_path / "eop.csv")
    np.testing.assert_allclose(back.cov, cov, rtol=1e-12, atol=1e-30)
    np.testing.assert_allclose(back.sigma, np.sqrt(np.einsum("nii->ni", cov)), rtol=1e-12)
    np.testing.assert_allclose(back.opk, e.opk, atol=1e-15)
    # units of the file: the sigmas' (m, deg) multiplied
    head = (tmp_path / "eop.csv").read_text().splitlines()[0].split(",")
    row = (tmp_path / "eop.csv").read_text().splitlines()[1].split(",")
    assert float(row[head.index("cov_X_phi")]) == pytest.approx(cov[0, 0, 4] * 180 / np.pi, rel=1e-12)
    assert float(row[head.index("cov_omega_kappa")]) == pytest.approx(cov[0, 3, 5] * (180 / np.pi) ** 2, rel=1e-12)
    # an old file (sigmas only, or nothing) still reads, without covariances
    old = EOPTable(["a"], np.zeros((1, 3)), np.zeros((1, 3)), np.array([[0.01] * 3 + [1e-4] * 3]))
    write_eop(tmp_path / "old.csv", old)
    o = read_eop(tmp_path / "old.csv")
    assert o.cov is None
    np.testing.assert_allclose(o.covariance()[0], np.diag(old.sigma[0] ** 2), rtol=1e-12)
    assert read_eop(_write(tmp_path, "bare.csv", "image_id,X,Y,Z,omega,phi,kappa\na,1,2,3,4,5,6\n")).cov is None


def _expect(path, line, column, text):
    with pytest.raises(InputError) as e:
        read_eop(path)
    assert e.value.line == line and e.value.column == column and str(path) in str(e.value), str(e.value)
    assert text in str(e.value), str(e.value)


def test_bad_eop_covariances_name_file_line_and_field(tmp_path):
    sig = "0.01,0.01,0.01,0.1,0.1,0.1"
    zeros = ",".join(["0"] * 15)
    ok = f"a,1,2,3,4,5,6,{sig},{zeros}\n"
    read_eop(_write(tmp_path, "ok.csv", HEAD + ok))
    # a correlation above 1: cov_X_omega > sigma_X sigma_omega
    bad = zeros.split(",")
    bad[COVS.index("cov_X_omega")] = "0.002"
    _expect(_write(tmp_path, "rho.csv", HEAD + ok + f"b,1,2,3,4,5,6,{sig},{','.join(bad)}\n"), 3, "cov_X_omega",
            "correlation above 1")
    # each correlation below 1 but the matrix not positive semidefinite
    bad = zeros.split(",")
    for name, v in (("cov_X_Y", "0.00009"), ("cov_X_Z", "0.00009"), ("cov_Y_Z", "-0.00009")):
        bad[COVS.index(name)] = v
    _expect(_write(tmp_path, "psd.csv", HEAD + f"b,1,2,3,4,5,6,{sig},{','.join(bad)}\n"), 2,
            "cov_X_Y…cov_phi_kappa", "not positive semidefinite")
    bad = zeros.split(",")
    bad[COVS.index("cov_Y_kappa")] = "x"
    _expect(_write(tmp_path, "nan.csv", HEAD + f"b,1,2,3,4,5,6,{sig},{','.join(bad)}\n"), 2, "cov_Y_kappa",
            "not a number")
    # a partial set, and covariances without sigmas
    part = HEAD.replace(",cov_phi_kappa", "")
    _expect(_write(tmp_path, "part.csv", part + f"a,1,2,3,4,5,6,{sig},{','.join(['0'] * 14)}\n"), 1, None,
            "missing cov_phi_kappa")
    nosig = "image_id,X,Y,Z,omega,phi,kappa," + ",".join(COVS) + "\n"
    _expect(_write(tmp_path, "nosig.csv", nosig + f"a,1,2,3,4,5,6,{zeros}\n"), 1, "cov_X_Y", "without the sigma")


def _random_joint(rng, ids, m=7) -> EOPJointCovariance:
    D = np.stack([_cov6(rng) for _ in ids])
    G = sp.random(6 * len(ids), m, density=0.4, random_state=1, format="csr") * 1e-3
    A = rng.normal(size=(m, m))
    return EOPJointCovariance(list(ids), D, G, A @ A.T)


def test_eop_cov_npz_round_trip_blocks_and_bad_files(tmp_path):
    rng = np.random.default_rng(5)
    j = _random_joint(rng, ["a", "b", "c"])
    write_eop_cov(tmp_path / "eop_cov.npz", j)
    back = read_eop_cov(tmp_path / "eop_cov.npz")
    full = sp.block_diag(list(j.D)).toarray() + j.G.toarray() @ j.M @ j.G.toarray().T
    np.testing.assert_allclose(back.block([0, 1, 2]), full, rtol=1e-13, atol=1e-20)
    np.testing.assert_allclose(back.block([2, 0], [1]), full[np.r_[12:18, 0:6]][:, 6:12], rtol=1e-13, atol=1e-20)
    np.testing.assert_allclose(back.marginals()[1], full[6:12, 6:12], rtol=1e-13, atol=1e-20)
    sub = back.subset(["c", "a"])
    np.testing.assert_allclose(sub.block([0, 1]), full[np.r_[12:18, 0:6]][:, np.r_[12:18, 0:6]], rtol=1e-13,
                               atol=1e-20)
    # against eop.csv: the same per-image covariances pass, another run's are refused
    eop = EOPTable(["c", "a"], np.zeros((2, 3)), np.zeros((2, 3)), cov=sub.marginals(), lines=[2, 3])
    assert check_against_eop(back, eop, "eop.csv", "eop_cov.npz").image_ids == ["c", "a"]
    other = EOPTable(["c", "a"], np.zeros((2, 3)), np.zeros((2, 3)), cov=sub.marginals() * 1.1, lines=[2, 3])
    with pytest.raises(InputError, match="not the same adjustment"):
        check_against_eop(back, other, "eop.csv", "eop_cov.npz")
    with pytest.raises(InputError, match="'x'"):
        check_against_eop(back, EOPTable(["x"], np.zeros((1, 3)), np.zeros((1, 3))), "eop.csv", "eop_cov.npz")
    # a D block that is not positive semidefinite, a wrong shape
    bad = _random_joint(rng, ["a", "b"])
    bad.D[1] = -np.eye(6)
    write_eop_cov(tmp_path / "bad.npz", bad)
    with pytest.raises(InputError) as e:
        read_eop_cov(tmp_path / "bad.npz")
    assert e.value.column == "D" and "'b'" in str(e.value) and "bad.npz" in str(e.value)
    z = dict(np.load(tmp_path / "eop_cov.npz"))
    z["G_shape"] = np.array([17, 7])
    np.savez(tmp_path / "shape.npz", **z)
    with pytest.raises(InputError) as e:
        read_eop_cov(tmp_path / "shape.npz")
    assert e.value.column == "G_shape"


@pytest.mark.parametrize("eliminate", ["points", "poses"])
def test_joint_eop_covariance_equals_dense_inverse(eliminate):
    """D + G M Gᵀ against σ0² J_e [(JᵀJ)⁻¹]_poses J_eᵀ over all images (the whitened Jacobian, dense)."""
    import pyceres

    from mmsba.ba.adjust import adjust, block_stats, eop_jacobian
    from mmsba.ba.eop_joint import joint_eop_covariance
    from mmsba.ba.resection import resect_images, start_points
    from mmsba.ba.synthetic import make_scene

    sc = make_scene(seed=3, n_stations=4, n_points=120, n_control=25, n_check=5)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    res, ba = adjust(sc.data, rep.cam_from_world, pts)
    ba.stats = block_stats(ba, eliminate)
    iids = sorted(res.eop)
    joint = joint_eop_covariance(ba, res, iids)
    keys = [("point", p) for p in ba.point_ids] + [("pose", i) for i in ba.image_ids]
    keys += [("camera", c) for c in ba.camera_ids if ba.free_camera_idx[c]]
    blocks = [ba.point_block(k) if kind == "point" else ba.pose_block(k) if kind == "pose" else ba.camera_block(k)
              for kind, k in keys]
    eo = pyceres.EvaluateOptions()
    eo.set_parameter_blocks(blocks)
    eo.set_residual_blocks(ba.residual_blocks())
    crs = ba.problem.evaluate_jacobian(eo)
    r, c, v = crs.to_tuple()
    J = np.zeros((crs.num_rows, crs.num_cols))
    np.add.at(J, (np.asarray(r), np.asarray(c)), np.asarray(v))
    Q = np.linalg.inv(J.T @ J)
    off, pose_cols = 0, {}
    for (kind, key), b in zip(keys, blocks, strict=True):
        n = ba.problem.parameter_block_tangent_size(b)
        if kind == "pose":
            pose_cols[key] = np.arange(off, off + n)
        off += n
    cols = np.concatenate([pose_cols[i] for i in iids])
    Je = sp.block_diag([eop_jacobian(np.array(ba.pose_block(i))) for i in iids]).toarray()
    ref = res.sigma0**2 * Je @ Q[np.ix_(cols, cols)] @ Je.T
    mine = joint.block(np.arange(len(iids)))
    scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
    assert np.abs(mine - ref).max() / 1.0 < 1e-6 * np.abs(ref).max()
    assert (np.abs(mine - ref) / scale).max() < 1e-6  # each entry to 1e-6 of its sigmas' product
    # the per-image blocks are eop.csv's, and the images do correlate (shared points and intrinsics)
    for k, i in enumerate(iids):
        np.testing.assert_allclose(mine[6 * k:6 * k + 6, 6 * k:6 * k + 6], res.eop_cov[i], rtol=1e-6,
                                   atol=1e-9 * np.abs(res.eop_cov[i]).max())
    rho = ref / scale
    np.fill_diagonal(rho, 0.0)
    off_image = np.kron(1 - np.eye(len(iids)), np.ones((6, 6))).astype(bool)
    assert np.abs(rho[off_image]).max() > 0.3


# --- the two-step uses the covariances: a stationary rig, where the GLS mean is the plain average ------

RPY = np.array([0.01, -0.02, 0.7])
LEVER = {"c1": np.array([0.1, 0.2, -0.5]), "c2": np.array([-0.3, 0.1, -0.4])}
OPK = {"c1": np.radians([10.0, 20.0, 30.0]), "c2": np.radians([-15.0, 35.0, 100.0])}


def _stationary_scene(n: int = 6):
    """A vehicle standing still (tiny trajectory sigmas): n exposures of two cameras, true EOPs."""
    lat, lon, h = ORIGIN.geodetic_from_enu(np.zeros(3))
    t = np.arange(0.0, 101.0)
    k = len(t)
    traj = Trajectory(TrajectoryTable(t, np.full(k, lat), np.full(k, lon), np.full(k, h), np.tile(RPY, (k, 1)),
                                      np.full((k, 3), 1e-9), np.full((k, 3), 1e-12)), ORIGIN)
    times = 10.0 * np.arange(1, n + 1)
    pose = traj.interpolate(times)
    ids, cams, tt, wfc = [], [], [], []
    for cid in ("c1", "c2"):
        bfc = body_from_cam_from_calibration(LEVER[cid], *OPK[cid])
        for j in range(n):
            ids.append(f"e{j}_{cid}")
            cams.append(cid)
            tt.append(times[j])
            wfc.append(pose.rigid(j) * bfc)
    return traj, Images(ids, cams, np.array(tt)), wfc, pose.rigid(0)


def _jacobian(world_from_body: Rigid3, world_from_cam: Rigid3) -> np.ndarray:
    """d(lever, rotation vector of body_from_cam) / d(X, Y, Z, omega, phi, kappa) by central differences."""
    from mmsba.geometry.rigid import eop_from_world_from_cam

    c0, opk0 = eop_from_world_from_cam(world_from_cam)
    R0 = (world_from_body.inverse() * world_from_cam).R
    J = np.zeros((6, 6))
    J[:3, :3] = world_from_body.R.T
    for j in range(3):
        d = np.zeros(3)
        d[j] = 1e-6
        Rp = (world_from_body.inverse() * world_from_cam_from_eop(c0, *(opk0 + d))).R
        Rm = (world_from_body.inverse() * world_from_cam_from_eop(c0, *(opk0 - d))).R
        J[3:, 3 + j] = (log_so3(R0.T @ Rp) - log_so3(R0.T @ Rm)) / 2e-6
    return J


def test_two_step_uses_the_full_and_the_joint_eop_covariance(tmp_path):
    """Per image P (strong position–attitude correlation), shared by all images S (like a datum error):
    the mean of n images has J (P / n + S) Jᵀ, and two cameras share J_a S J_bᵀ; with eop.csv alone
    (images independent) J (P + S) Jᵀ / n and no cross term; with the sigmas alone the diagonal of P + S."""
    n = 6
    traj, images, wfc, wfb = _stationary_scene(n)
    rng = np.random.default_rng(7)
    P, S = _cov6(rng), 0.5 * _cov6(rng)
    N = len(images)
    joint = EOPJointCovariance(images.ids, np.tile(P, (N, 1, 1)), sp.csr_matrix(np.tile(np.eye(6), (N, 1))), S)
    write_eop(tmp_path / "eop.csv", EOPTable.from_poses(images.ids, wfc, cov=np.tile(P + S, (N, 1, 1))))
    write_eop_cov(tmp_path / "eop_cov.npz", joint)
    eop = read_eop(tmp_path / "eop.csv")
    joint = check_against_eop(read_eop_cov(tmp_path / "eop_cov.npz"), eop, tmp_path / "eop.csv",
                              tmp_path / "eop_cov.npz")
    Jc = {cid: _jacobian(wfb, wfc[images.camera_ids.index(cid)]) for cid in ("c1", "c2")}

    def stated(cal, res, a, b=None):
        """(lever, rotation vector) covariance of camera a (or cross with b) the calibration states."""
        Ta = np.linalg.inv(res[a].to_opk)
        if b is None:
            return Ta @ cal.cameras[a].covariance @ Ta.T
        return Ta @ cal.cross_covariance(a, b) @ np.linalg.inv(res[b].to_opk).T

    cal, res = two_step(eop, images, traj, eop_joint=joint)
    assert cal.meta["eop_errors"]["between_images"]
    for cid, J in Jc.items():
        want = J @ (P / n + S) @ J.T
        np.testing.assert_allclose(stated(cal, res, cid), want, rtol=1e-5, atol=1e-6 * np.abs(want).max())
    want = Jc["c1"] @ S @ Jc["c2"].T
    np.testing.assert_allclose(stated(cal, res, "c1", "c2"), want, rtol=1e-5, atol=1e-6 * np.abs(want).max())

    cal, res = two_step(eop, images, traj)  # eop.csv's full 6×6, images independent
    assert "covariance columns" in cal.meta["eop_errors"]["source"]
    for cid, J in Jc.items():
        want = J @ (P + S) @ J.T / n
        np.testing.assert_allclose(stated(cal, res, cid), want, rtol=1e-5, atol=1e-6 * np.abs(want).max())
    assert np.abs(stated(cal, res, "c1", "c2")).max() < 1e-6 * np.abs(want).max()

    diag = EOPTable(eop.image_ids, eop.center, eop.opk, eop.sigma)  # sigmas only: the correlations are lost
    cal, res = two_step(diag, images, traj)
    J = Jc["c1"]
    want = J @ np.diag(np.diag(P + S)) @ J.T / n
    np.testing.assert_allclose(stated(cal, res, "c1"), want, rtol=1e-5, atol=1e-6 * np.abs(want).max())
    assert not np.allclose(want, J @ (P + S) @ J.T / n, rtol=0.05)
