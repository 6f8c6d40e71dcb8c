"""Joint covariance of all adjusted EOPs of a field adjustment, in the exact factor form

    Cov(EOP) = D + G M Gᵀ   (6N × 6N; X, Y, Z in m, omega, phi, kappa in rad; scaled by σ0²)

that :mod:`mmsba.io.eop_cov` writes beside eop.csv (``eop_cov.npz``). It comes from the adjustment's own
normal-equation statistics (:class:`mmsba.adjust.stats.BlockStats`, unit weight, tangent space, which keeps ``Y``):

* poses eliminated (Schur complement on the poses, the usual case of a calibration field: fewer point
  coordinates than pose parameters): pose e has x_e = A_e⁻¹(b_e − B_e x_K), so
  ``Cov(e, f) = δ_ef A_e⁻¹ + Y_e Q_KK Y_fᵀ`` with ``Y_e = A_e⁻¹ B_e``. Then D = σ0² J_e A_e⁻¹ J_eᵀ
  (block diagonal), G = σ0 J Y (sparse: an image touches only its points and its camera), M = Q_KK;
* points eliminated: the poses are kept blocks, D = 0, G = σ0 J (block diagonal), M = the poses' part of
  Q_KK (dense 6N × 6N).

J_e is the EOP Jacobian of the pose block's tangent (:func:`mmsba.adjust.tangent.eop_jacobian`). Images held
fixed by a minimal datum have zero rows. The correlations between images come from the points they
share (control and tie points) and the intrinsics of their camera (the principal point included).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from mmsba.adjust.tangent import eop_jacobians
from mmsba.ba.adjust import AdjustmentResult, BAProblem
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
    Je = dict(zip(image_ids, eop_jacobians(np.array([ba.pose_block(i) for i in image_ids]).reshape(-1, 7)),
                  strict=True))
    D = np.zeros((n, 6, 6))
    if st.eliminated == "poses":
        nK = st.Qkk.shape[0]
        ks = [k for k, i in enumerate(image_ids) if ("pose", i) in st.elim]
        es = np.array([st.elim[("pose", image_ids[k])] for k in ks], dtype=np.int64)
        Jk = np.array([Je[image_ids[k]] for k in ks]).reshape(-1, 6, 6)
        D[ks] = s0**2 * Jk @ st.Ainv[es][:, :6, :6] @ np.swapaxes(Jk, 1, 2)
        Gd = np.zeros((n, 6, nK))
        Gd[ks] = s0 * Jk @ st.Y[es][:, :6]  # Y_e = A_e⁻¹ B_e, kept by the statistics
        G = sp.csr_matrix(Gd.reshape(6 * n, nK))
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

