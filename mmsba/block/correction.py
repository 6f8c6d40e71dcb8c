"""The trajectory correction as a function of time: every epoch of trajectory.csv corrected by the
block adjustment, with sigmas (issue 14).

The correction is the navigation error e(t) (the smoother's error state, estimate − truth) estimated at
any time t from the adjusted unknowns of the interval around t: the full states x_a, x_b on its two knots
and the pose errors z_k of its exposures (:mod:`mmsba.block.prior`). By the chain's Markov property e(t)
depends on the rest of the block only through them, so the exact estimate is the regression

    ê(t) = K_t ẑ,  K_t = Cov(e(t), z) Cov(z)⁻¹,  Cov(ê(t) − e(t)) = K_t Σ_z K_tᵀ + Cov(e(t) | z)

with Σ_z the adjustment's covariance of z (its pose and knot blocks) and every prior covariance from the
chain (``Cov(e_i, e_k) = B_i … B_{k−1} P_k``, the errors between stored epochs interpolated linearly as
the chain defines them). Nothing is tuned: the "knots with a random-walk prior" of the issue are the
chain's own knots with the smoother's own dynamics between them; the knot spacing changes only the cost.
Between exposures the correction follows the INS error dynamics (velocity and attitude errors integrate
into position), not a straight line.
"""

from __future__ import annotations

import numpy as np

from mmsba.adjust.tangent import body_pose_error, body_pose_error_jacobian
from mmsba.block.adjust import BlockResult
from mmsba.block.prior import joint_states
from mmsba.georef.poses import _parameter_transform
from mmsba.io.trajectory import TrajectoryTable


def corrected_trajectory(result: BlockResult) -> tuple[TrajectoryTable, np.ndarray, np.ndarray]:
    """The project trajectory corrected at every epoch, its sigmas, and the corrections.

    Returns (table with sigma columns, corrections (N, 6): E, N, U m and roll, pitch, heading rad that were
    subtracted, covariances (N, 6, 6) of the corrected values over the same parameters)."""
    st = result.state
    kc, stats, traj = st["chain"], st["stats"], st["trajectory"]
    chain = st["chain_cov"]
    n = kc.n
    t = traj.time
    slots, G = chain.time_rows(t)
    wts = np.abs(G).sum(axis=(2, 3))  # > 0 where a slot contributes
    knot_t = kc.knot_times
    interval_rows = np.clip(np.searchsorted(knot_t, t, side="right") - 1, 0, len(knot_t) - 2)
    e_hat = np.zeros((len(t), 6))  # pose part [dr, psi] ECEF
    e_cov = np.zeros((len(t), 6, 6))
    pose_blocks, knot_blocks, nav, M = st["pose_blocks"], st["knot_blocks"], st["nav"], st["M"]
    jit = st["jitter"]
    for j in range(len(knot_t) - 1):
        rows = np.flatnonzero(interval_rows == j)
        if rows.size == 0:
            continue
        a, b = kc.knot_epochs[j], kc.knot_epochs[j + 1]
        inside = np.flatnonzero(kc.interval_of_exposure == j)
        need = np.unique(np.concatenate([slots[rows][wts[rows] > 0], [a, b]]))
        ep = np.unique(np.concatenate([need, kc.exposure_epochs[inside], [a, b]]))
        C = joint_states(chain, ep)
        pos = {e: i for i, e in enumerate(ep)}
        # z = (x_a, the exposures' pose errors, x_b) as rows Gz over the full states at ep
        dz = 2 * n + 6 * len(inside)
        Gz = np.zeros((dz, n * len(ep)))
        Gz[:n, pos[a] * n:pos[a] * n + n] = np.eye(n)
        for i, k in enumerate(inside):
            c0 = pos[kc.exposure_epochs[k]] * n
            Gz[n + 6 * i:n + 6 * i + 6, c0:c0 + n] = kc.exposure_rows[k]
        Gz[-n:, pos[b] * n:pos[b] * n + n] = np.eye(n)
        Czz = Gz @ C @ Gz.T
        for i, k in enumerate(inside):
            if jit is not None:
                s = n + 6 * i
                Czz[s:s + 6, s:s + 6] += jit[k]
        # the adjusted z and its covariance from the pose and knot blocks
        kept = [("knot", j)] + [("pose", int(k)) for k in inside] + [("knot", j + 1)]
        sl = [stats.kept[key] for key in kept]
        idx = np.concatenate([np.arange(s.start, s.stop) for s in sl])
        Q = stats.Qkk[np.ix_(idx, idx)]
        Jz = np.zeros((dz, len(idx)))
        z = np.zeros(dz)
        Jz[:n, :n] = np.eye(n)
        z[:n] = knot_blocks[j]
        for i, k in enumerate(inside):
            blk = np.asarray(pose_blocks[k])
            D = body_pose_error_jacobian(blk, nav[k][2])
            r0, c0 = n + 6 * i, n + 6 * i
            Jz[r0:r0 + 6, c0:c0 + 6] = -M[k] @ D
            z[r0:r0 + 6] = -M[k] @ body_pose_error(blk, *nav[k])
        Jz[-n:, -n:] = np.eye(n)
        z[-n:] = knot_blocks[j + 1]
        Sz = Jz @ Q @ Jz.T
        # regression of the full state at every needed stored epoch on z
        ne = len(need)
        ei = np.concatenate([pos[m] * n + np.arange(n) for m in need]).astype(int)
        Cez = C[ei] @ Gz.T
        K = np.linalg.solve(Czz, Cez.T).T  # (n ne, dz)
        Ccond = C[np.ix_(ei, ei)] - K @ Cez.T
        at = {m: i for i, m in enumerate(need)}
        for r in rows:
            Wm = np.zeros((6, n * ne))  # the pose error at t_r from its epochs' full states (time_rows)
            for s in range(2):
                if np.any(G[r, s]):
                    q = at[slots[r, s]]
                    Wm[:, n * q:n * q + n] += G[r, s]
            Kt = Wm @ K
            e_hat[r] = Kt @ z
            e_cov[r] = Kt @ Sz @ Kt.T + Wm @ Ccond @ Wm.T
    # [dr, psi] ECEF → world [δp, ε] → trajectory parameters
    Rwe = traj.frame.ecef_from_world.T
    Rb = np.zeros((6, 6))
    Rb[:3, :3] = Rwe
    Rb[3:, 3:] = Rwe
    rpy = traj.table.rpy
    T = _parameter_transform(traj, traj.position, rpy) @ Rb
    delta = np.einsum("nij,nj->ni", T, e_hat)
    cov = np.einsum("nij,njk,nlk->nil", T, e_cov, T)
    pos = traj.position - delta[:, :3]
    geo = traj.frame.geodetic_from_enu(pos)
    new_rpy = (rpy - delta[:, 3:] + np.pi) % (2 * np.pi) - np.pi
    sig = np.sqrt(np.clip(np.einsum("nii->ni", cov), 0.0, None))
    table = TrajectoryTable(t.copy(), geo[:, 0], geo[:, 1], geo[:, 2], new_rpy, sig[:, :3], sig[:, 3:])
    return table, delta, cov
