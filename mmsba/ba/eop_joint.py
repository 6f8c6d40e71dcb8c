"""Joint covariance of all adjusted EOPs of a field adjustment, in the exact factor form

    Cov(EOP) = D + G M Gᵀ   (6N × 6N; X, Y, Z in m, omega, phi, kappa in rad; scaled by σ0²)

that :mod:`mmsba.io.eop_cov` writes beside eop.csv (``eop_cov.npz``). It comes from the adjustment's own
normal-equation statistics (:class:`mmsba.ba.adjust.BlockStats`, unit weight, tangent space):

* poses eliminated (Schur complement on the poses, the usual case of a calibration field: fewer point
  coordinates than pose parameters): pose e has x_e = A_e⁻¹(b_e − B_e x_K), so
  ``Cov(e, f) = δ_ef A_e⁻¹ + Y_e Q_KK Y_fᵀ`` with ``Y_e = A_e⁻¹ B_e``. Then D = σ0² J_e A_e⁻¹ J_eᵀ
  (block diagonal), G = σ0 J Y (sparse: an image touches only its points and its camera), M = Q_KK;
* points eliminated: the poses are kept blocks, D = 0, G = σ0 J (block diagonal), M = the poses' part of
  Q_KK (dense 6N × 6N).

J_e is the EOP Jacobian of the pose block's tangent (:func:`mmsba.ba.adjust.eop_jacobian`). Images held
fixed by a minimal datum have zero rows. The correlations between images come from the points they
share (control and tie points) and the intrinsics of their camera (the principal point included).
"""

from __future__ import annotations

import numpy as np
import pyceres
import scipy.sparse as sp

from mmsba.ba.adjust import AdjustmentResult, BAProblem, eop_jacobian
from mmsba.io.eop_cov import EOPJointCovariance


def joint_eop_covariance(ba: BAProblem, res: AdjustmentResult, image_ids: list[int],
                         names: list[str] | None = None) -> EOPJointCovariance:
    """The factor form above for the images ``image_ids`` (engine ids, in eop.csv order); ``names``: their
    project ids (default: str of the engine ids). Needs ``ba.stats`` of the result (control or minimal
    datum; the inner datum's S-transformed covariances are not in these statistics)."""
    st = ba.stats
    if st is None:
        raise ValueError("the adjustment kept no normal-equation statistics")
    if res.datum == "inner":
        raise ValueError("the joint EOP covariance is not available for the inner datum")
    names = names if names is not None else [str(i) for i in image_ids]
    n = len(image_ids)
    s0 = float(res.sigma0)
    Je = {i: eop_jacobian(np.array(ba.pose_block(i))) for i in image_ids}
    D = np.zeros((n, 6, 6))
    if st.eliminated == "poses":
        nK = st.Qkk.shape[0]
        B = _pose_coupling(ba, st, image_ids, nK)  # (6n, nK) sparse, rows of fixed images zero
        Ainv = np.zeros((n, 6, 6))
        for k, i in enumerate(image_ids):
            if ("pose", i) in st.elim:
                Ainv[k] = st.Ainv[st.elim[("pose", i)]][:6, :6]
                D[k] = s0**2 * Je[i] @ Ainv[k] @ Je[i].T
        JA = sp.block_diag([s0 * Je[i] @ Ainv[k] for k, i in enumerate(image_ids)], format="csr")
        G = (JA @ B).tocsr()
        M = st.Qkk
    else:
        cols = [st.kept.get(("pose", i)) for i in image_ids]
        sel = [np.arange(c.start, c.stop) for c in cols if c is not None]
        idx = np.concatenate(sel) if sel else np.zeros(0, dtype=np.int64)
        M = st.Qkk[np.ix_(idx, idx)]
        off = 0
        rows, cc, vals = [], [], []
        for k, (i, c) in enumerate(zip(image_ids, cols, strict=True)):
            if c is None:
                continue
            r, q = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")
            rows.append((6 * k + r).ravel())
            cc.append((off + q).ravel())
            vals.append((s0 * Je[i]).ravel())
            off += 6
        G = sp.csr_matrix((np.concatenate(vals) if vals else np.zeros(0),
                           (np.concatenate(rows) if rows else np.zeros(0, int),
                            np.concatenate(cc) if cc else np.zeros(0, int))), shape=(6 * n, off))
    G.eliminate_zeros()
    return EOPJointCovariance(list(names), D, G, 0.5 * (M + M.T), sigma0=s0)


def _pose_coupling(ba: BAProblem, st, image_ids: list[int], nK: int) -> sp.csr_matrix:
    """B = J_Eᵀ J_K (6n × nK, unit weight, tangent space) of the eliminated pose blocks, the kept columns
    in the order of ``st.kept``."""
    prob = ba.problem
    kept_blocks = []
    for (kind, key), sl in st.kept.items():
        blk = ba.point_block(key) if kind == "point" else ba.camera_block(key)
        kept_blocks.append((blk, sl))
    pose_blocks = [(k, ba.pose_block(i)) for k, i in enumerate(image_ids) if ("pose", i) in st.elim]
    eo = pyceres.EvaluateOptions()
    eo.set_parameter_blocks([b for b, _ in kept_blocks] + [b for _, b in pose_blocks])
    eo.set_residual_blocks(ba.residual_blocks())
    crs = prob.evaluate_jacobian(eo)
    rows, cols, vals = (np.asarray(x) for x in crs.to_tuple())
    # column map: evaluated column → kept column (≥ 0) or pose row (encoded as −1 − row)
    cmap = []
    for blk, sl in kept_blocks:
        size = prob.parameter_block_tangent_size(blk)
        if size != sl.stop - sl.start:
            raise ValueError("kept block sizes disagree with the adjustment's statistics")
        cmap.append(np.arange(sl.start, sl.stop))
    for k, blk in pose_blocks:
        cmap.append(-1 - (6 * k + np.arange(prob.parameter_block_tangent_size(blk))))
    cmap = np.concatenate(cmap)
    m = cmap[cols]
    is_k = m >= 0
    JK = sp.csr_matrix((vals[is_k], (rows[is_k], m[is_k])), shape=(crs.num_rows, nK))
    JE = sp.csr_matrix((vals[~is_k], (rows[~is_k], -1 - m[~is_k])), shape=(crs.num_rows, 6 * len(image_ids)))
    return (JE.T @ JK).tocsr()
