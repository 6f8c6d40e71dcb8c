"""One statistics step for every adjustment: σ0, covariances and redundancy numbers of a solved problem.

All from the whitened Jacobian J (unit a-priori variance) that Ceres evaluates in tangent space: the
normal equations N = JᵀJ are reduced by a Schur complement that eliminates the blocks of one kind —
points or poses, whichever leaves the smaller reduced system, provided every residual row touches at
most one block of that kind — so that it scales to tens of thousands of observations. Covariances are
then σ0² N⁻¹ blocks (as Australis reports them), redundancy numbers r = 1 − diag(J N⁻¹ Jᵀ) for
Baarda's w-tests (w = e / √r).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pyceres
import scipy.sparse as sp

from mmsba.adjust.degenerate import DegenerateAdjustmentError, check_blocks, conditioned_inverse

#: a parameter block of the statistics: (kind, key, the live array); kinds: point, pose, camera, sensor, ...
Block = tuple[str, int, np.ndarray]


@dataclass
class BlockStats:
    """Hat-matrix diagonal and covariance blocks (tangent space, unit a-priori variance).

    An eliminated block e has the covariance ``Ainv[e] + P[e]`` with ``P[e] = Y_e Qkk Y_eᵀ``
    (``Y_e = A_e⁻¹ B_e``, padded to the largest eliminated block); kept blocks are slices of ``Qkk``."""

    h: np.ndarray
    n_unknowns: int
    eliminated: str
    Qkk: np.ndarray
    kept: dict[tuple[str, int], slice]
    elim: dict[tuple[str, int], int]
    elim_size: dict[tuple[str, int], int]
    Ainv: np.ndarray
    P: np.ndarray
    Y: np.ndarray
    #: the whitened Jacobian split as in the elimination: per row its eliminated block (-1: none) and that block's
    #: (padded) values, and the kept columns (sparse); for :func:`downdated_hat`
    row_e: np.ndarray | None = None
    JE: np.ndarray | None = None
    JK: sp.csr_matrix | None = None

    def cov(self, kind: str, key: int) -> np.ndarray | None:
        """Covariance of block (kind, id); None for blocks not in the statistics (held constant)."""
        if (kind, key) in self.kept:
            sl = self.kept[(kind, key)]
            return self.Qkk[sl, sl]
        if (kind, key) in self.elim:
            e = self.elim[(kind, key)]
            n = self.elim_size[(kind, key)]
            return (self.Ainv[e] + self.P[e])[:n, :n]
        return None

    def cross(self, a: tuple[str, int], b: tuple[str, int]) -> np.ndarray:
        """Cross-covariance of two kept blocks."""
        return self.Qkk[self.kept[a], self.kept[b]]

    def joint_eliminated(self, keys: list[tuple[str, int]]) -> np.ndarray:
        """Joint covariance of eliminated blocks (their sizes stacked in order): ``A_e⁻¹`` on the diagonal
        blocks plus ``Y_e Qkk Y_fᵀ`` between every pair (the kept unknowns they share: poses, knots, …)."""
        idx = [self.elim[k] for k in keys]
        n = [self.elim_size[k] for k in keys]
        Y = np.concatenate([self.Y[e, :m] for e, m in zip(idx, n, strict=True)], axis=0)
        C = Y @ self.Qkk @ Y.T
        o = np.concatenate([[0], np.cumsum(n)])
        for i, (e, m) in enumerate(zip(idx, n, strict=True)):
            C[o[i]:o[i + 1], o[i]:o[i + 1]] += self.Ainv[e, :m, :m]
        return 0.5 * (C + C.T)


def sigma0(e: np.ndarray, n_unknowns: int) -> tuple[float, int]:
    """A-posteriori σ0 of whitened residuals ``e`` and the redundancy (rows − unknowns; full rank)."""
    red = len(e) - n_unknowns
    return (float(np.sqrt(e @ e / red)) if red > 0 else float("nan")), red


def w_tests(e: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Baarda's w = e / √r and the redundancy numbers r = 1 − h of whitened residuals."""
    r = np.clip(1.0 - h, 1e-12, None)
    return e / np.sqrt(r), r


@dataclass
class WhitenedJacobian:
    """The whitened Jacobian of a problem at its current values (tangent columns, CRS triplets), with the
    tangent size of each variable block: the statistics' only input from Ceres, so that the rest of
    :func:`block_stats` can run on another thread while Ceres moves the values."""

    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    n_rows: int
    sizes: list[int]


def whitened_jacobian(problem: pyceres.Problem, blocks: list[Block], residual_blocks: list,
                      threads: int = 1) -> WhitenedJacobian:
    """Evaluate the whitened Jacobian of ``residual_blocks`` over ``blocks`` (``threads``: see :func:`block_stats`)."""
    sizes = [problem.parameter_block_tangent_size(b) for _, _, b in blocks]
    eo = pyceres.EvaluateOptions()
    eo.num_threads = threads
    eo.apply_loss_function = False
    eo.set_parameter_blocks([b for _, _, b in blocks])
    eo.set_residual_blocks(residual_blocks)
    crs = problem.evaluate_jacobian(eo)
    rows, cols, vals = (np.asarray(x) for x in crs.to_tuple())
    return WhitenedJacobian(rows, cols, vals, crs.num_rows, sizes)


def block_stats(problem: pyceres.Problem, blocks: list[Block], residual_blocks: list, eliminate: str = "auto",
                chunk: int = 4096, label: Callable[[str, int], str] | None = None,
                component: Callable[[str, int, int], str] | None = None, what: str = "adjustment",
                threads: int = 1, jacobian: WhitenedJacobian | None = None, blas_threads: int = 1) -> BlockStats:
    """Statistics of the variable ``blocks`` over ``residual_blocks``, eliminating the points or the poses
    ("auto": the cheaper of those allowed: a kind is allowed when no residual row touches two of its blocks).

    Singular or numerically singular normal equations are refused
    (:class:`mmsba.adjust.degenerate.DegenerateAdjustmentError`), naming the blocks by ``label(kind, id)`` and
    the columns by ``component(kind, id, offset)``; ``what`` names the adjustment. BLAS runs on one thread
    (mid-sized products: on a shared 2-core machine a second thread spins more CPU than it saves). ``threads``:
    Ceres threads evaluating the Jacobian, only for problems without Python cost functions (a Python cost
    evaluated on a Ceres thread waits for the GIL that the calling thread holds: a deadlock). ``jacobian``:
    the Jacobian already evaluated (:func:`whitened_jacobian`, same blocks; ``problem`` is then not touched).
    ``blas_threads``: BLAS threads for the two large dense products (the reduced normal equations and their
    inverse), for a caller that runs nothing else meanwhile."""
    from threadpoolctl import threadpool_limits

    if jacobian is None:
        jacobian = whitened_jacobian(problem, blocks, residual_blocks, threads)
    with threadpool_limits(limits=1, user_api="blas"):
        return _block_stats(jacobian, blocks, eliminate, chunk, label, component, what, blas_threads)


def _block_stats(jac: WhitenedJacobian, blocks, eliminate, chunk, label, component, what,
                 blas_threads: int = 1) -> BlockStats:
    from threadpoolctl import threadpool_limits

    label = label or (lambda kind, key: f"{kind} {key}")
    component = component or (lambda kind, key, off: f"{label(kind, key)} ({off})")
    sizes = jac.sizes
    starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    n_cols = int(starts[-1])
    rows, cols, vals, n_rows = jac.rows, jac.cols, jac.vals, jac.n_rows
    col_block = np.repeat(np.arange(len(blocks)), sizes)
    code = {"point": 0, "pose": 1}
    kcode = np.array([code.get(k, 2) for k, _, _ in blocks], dtype=np.int8)
    blk_nz = col_block[cols]  # block of each non-zero

    def allowed(kind: str) -> bool:  # no row with entries in two blocks of the kind (CRS: rows in order)
        m = kcode[blk_nz] == code[kind]
        r, b = rows[m], blk_nz[m]
        return not np.any((np.diff(r) == 0) & (np.diff(b) != 0))

    dim = {k: sum(s for (kk, _, _), s in zip(blocks, sizes, strict=True) if kk == k) for k in ("point", "pose")}
    if eliminate == "auto":
        ok = [k for k in ("point", "pose") if dim[k] and allowed(k)]
        ekind = max(ok, key=lambda k: (dim[k], k == "point")) if ok else "point"
    else:
        ekind = {"points": "point", "poses": "pose"}[eliminate]
        if dim[ekind] and not allowed(ekind):
            raise ValueError(f"{what}: a residual touches two {ekind} blocks: they cannot be eliminated")
    kmax = 3 if ekind == "point" else 6
    col_off = np.arange(n_cols) - starts[col_block]
    is_e_block = kcode == code[ekind]
    e_index = np.cumsum(is_e_block) - 1  # block -> eliminated index
    kept_cols = np.flatnonzero(~is_e_block[col_block])
    k_of_col = np.full(n_cols, -1, dtype=np.int64)
    k_of_col[kept_cols] = np.arange(len(kept_cols))
    nK = len(kept_cols)
    nE = int(is_e_block.sum())
    in_e = is_e_block[blk_nz]
    # Eliminated part: per row its block and (padded) values.
    row_e = np.full(n_rows, -1, dtype=np.int64)
    row_e[rows[in_e]] = e_index[blk_nz[in_e]]
    JE = np.zeros((n_rows, kmax))
    JE[rows[in_e], col_off[cols[in_e]]] = vals[in_e]
    kr, kc, kv = rows[~in_e], k_of_col[cols[~in_e]], vals[~in_e]
    JK = sp.csr_matrix((kv, (kr, kc)), shape=(n_rows, nK))
    has_e = row_e >= 0
    re, JEh = row_e[has_e], JE[has_e]
    A = np.zeros((nE, kmax, kmax))
    for i in range(kmax):
        for j in range(i, kmax):
            A[:, i, j] = A[:, j, i] = np.bincount(re, weights=JEh[:, i] * JEh[:, j], minlength=nE)
    e_sizes = np.array([s for (k, _, _), s in zip(blocks, sizes, strict=True) if k == ekind], dtype=np.int64)
    pad = np.arange(kmax)[None, :] >= e_sizes[:, None]  # (nE, kmax) padded axes
    ii, jj = np.nonzero(pad)
    A[ii, jj, :] = 0.0
    A[ii, :, jj] = 0.0
    A[ii, jj, jj] = 1.0
    try:
        check_blocks(A, [label(k, key) for k, key, _ in blocks if k == ekind], what)
    except DegenerateAdjustmentError as err:
        keys = [(k, key) for k, key, _ in blocks if k == ekind]
        err.blocks = [keys[i] for i in err.indices]  # (kind, key) of the singular eliminated blocks
        raise
    Ainv = np.linalg.inv(A) if nE else A
    Ainv[ii, jj, :] = 0.0
    Ainv[ii, :, jj] = 0.0
    # B_e = J_Eᵀ J_K per eliminated block, on the kept columns its rows touch (sub_e, padded to the longest).
    me = has_e[kr]
    er = row_e[kr[me]]
    ukey, pos = np.unique(er * nK + kc[me], return_inverse=True)
    ue, uc = ukey // nK, ukey % nK
    first = np.searchsorted(ue, np.arange(nE))
    L_e = np.diff(np.r_[first, len(ukey)])
    Lmax = int(L_e.max()) if nE else 0
    pos = pos - first[er]  # position of each such non-zero in its block's sub_e
    upos = np.arange(len(ukey)) - first[ue]
    subidx = np.full((nE, Lmax), nK, dtype=np.int64)
    subidx[ue, upos] = uc
    Bd = np.zeros((nE, kmax, Lmax))
    flat = er * Lmax + pos
    wv = kv[me]
    JEk = JE[kr[me]]
    for i in range(kmax):
        Bd[:, i, :] = np.bincount(flat, weights=JEk[:, i] * wv, minlength=nE * Lmax).reshape(nE, Lmax)
    Yd = Ainv @ Bd  # Y_e = A_e⁻¹ B_e on sub_e
    # Reduced normal equations S = J_Kᵀ J_K − Σ_e B_eᵀ A_e⁻¹ B_e, the sum as Wᵀ W with W_e = L_e⁻¹ B_e (A_e = L_e L_eᵀ).
    S = (JK.T @ JK).toarray()
    if nE:
        W = np.linalg.inv(np.linalg.cholesky(A)) @ Bd
        per = max(1, (1 << 22) // max(1, kmax * (nK + 1)))
        for e0 in range(0, nE, per):
            e1 = min(nE, e0 + per)
            Wf = np.zeros((e1 - e0, nK + 1, kmax))
            Wf[np.arange(e1 - e0)[:, None], subidx[e0:e1]] = np.swapaxes(W[e0:e1], 1, 2)
            Wf = np.ascontiguousarray(np.swapaxes(Wf[:, :nK], 1, 2).reshape(-1, nK))
            with threadpool_limits(limits=blas_threads, user_api="blas"):
                S -= Wf.T @ Wf
    S = 0.5 * (S + S.T)
    with threadpool_limits(limits=blas_threads, user_api="blas"):
        Qkk = conditioned_inverse(S, lambda: [component(blocks[col_block[j]][0], blocks[col_block[j]][1],
                                                         int(col_off[j])) for j in kept_cols], what)
    # Hat diagonal per row r (eliminated block e): J_E A⁻¹ J_Eᵀ + g Qkk gᵀ with g = J_E Y_e − J_K, expanded as
    # J_E P_e J_Eᵀ − 2 J_E Z_e J_Kᵀ + J_K Qkk J_Kᵀ (Z_e = Y_e Qkk, needed on sub_e only, P_e = Z_e Y_eᵀ); per row
    # only the few non-zeros of J_E (≤ 6) and J_K (its point or pose and its camera).
    # Z_e on sub_e: per block from Q's gathered sub-block, or (when the gathers would cost more than the flops, as
    # with few eliminated blocks that touch many kept ones) one dense product Y Qkk.
    Zd = np.zeros_like(Yd)
    P = np.zeros((nE, kmax, kmax))
    if 100 * int(np.sum(L_e.astype(np.float64) ** 2)) < nE * kmax * nK * nK:
        for e in range(nE):
            s = subidx[e, : L_e[e]]
            Zd[e, :, : L_e[e]] = Yd[e, :, : L_e[e]] @ Qkk.take(s, 0).take(s, 1)
            P[e] = Zd[e, :, : L_e[e]] @ Yd[e, :, : L_e[e]].T
    elif nE:
        Yfull = np.zeros((nE, nK + 1, kmax))
        Yfull[np.arange(nE)[:, None], subidx] = np.swapaxes(Yd, 1, 2)
        Zfull = (np.swapaxes(Yfull[:, :nK], 1, 2).reshape(-1, nK) @ Qkk).reshape(nE, kmax, nK)
        Zfull = np.concatenate([Zfull, np.zeros((nE, kmax, 1))], axis=2)
        Zd = np.take_along_axis(Zfull, np.broadcast_to(subidx[:, None, :], Yd.shape), axis=2)
        P = np.einsum("eil,ejl->eij", Zd, Yd)
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    # The per-row gathers in chunks: large fresh temporaries cost more in page faults than their arithmetic.
    h = np.zeros(n_rows)
    if nE:
        e_of = np.maximum(row_e, 0)
        M = Ainv + P
        for s0 in range(0, n_rows, chunk):
            sl = slice(s0, s0 + chunk)
            h[sl] = np.einsum("ri,rij,rj->r", JE[sl], M[e_of[sl]], JE[sl])
        Zt = np.ascontiguousarray(np.swapaxes(Zd, 1, 2))  # (nE, Lmax, kmax): each non-zero gathers one row
        t2 = np.empty(len(er))
        for s0 in range(0, len(er), 8 * chunk):
            sl = slice(s0, s0 + 8 * chunk)
            t2[sl] = np.einsum("ni,ni->n", JEk[sl], Zt[er[sl], pos[sl]])
        h -= 2.0 * np.bincount(kr[me], weights=wv * t2, minlength=n_rows)
    JK.sort_indices()
    h += _row_quadratic_forms(JK, Qkk, chunk)
    Y = np.zeros((nE, nK + 1, kmax))
    if nE:
        Y[np.arange(nE)[:, None], subidx] = np.swapaxes(Yd, 1, 2)
    Y = np.swapaxes(Y[:, :nK], 1, 2)
    kept, elim, elim_size = {}, {}, {}
    for b, ((kind, key, _), size) in enumerate(zip(blocks, sizes, strict=True)):
        if is_e_block[b]:
            elim[(kind, key)] = int(e_index[b])
            elim_size[(kind, key)] = size
        else:
            k0 = int(k_of_col[starts[b]])
            kept[(kind, key)] = slice(k0, k0 + size)
    return BlockStats(h, n_cols, "points" if ekind == "point" else "poses", Qkk, kept, elim, elim_size, Ainv, P, Y,
                      row_e, JE, JK)


def downdated_hat(stats: BlockStats, keep: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Hat-matrix diagonal of the rows ``keep`` (bool over the rows of ``stats``) once the other rows are taken out
    of the problem, at the linearisation of ``stats`` (a snooping round that removed a few measurements and
    re-solved moves the solution by a fraction of σ, the Jacobian by far less). Sherman–Morrison–Woodbury with
    the removed rows D: N'⁻¹ = N⁻¹ + X M⁻¹ Xᵀ, X = N⁻¹ Dᵀ, M = I − D X, so h'_r = h_r + u_r M⁻¹ u_rᵀ with
    u_r = J_r X; N⁻¹ applied through the Schur blocks (x_K = Qkk (d_K − Σ_e Y_eᵀ d_e), x_e = A_e⁻¹ d_e − Y_e x_K).
    Cost: a few products with the q removed rows instead of the whole statistics step."""
    if stats.JK is None:
        raise ValueError("these statistics keep no Jacobian: downdated_hat needs block_stats' output")
    keep = np.asarray(keep, dtype=bool)
    drop = np.flatnonzero(~keep)
    if len(drop) == 0:
        return stats.h.copy()
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _downdated_hat(stats, keep, drop, chunk)


def _downdated_hat(stats: BlockStats, keep: np.ndarray, drop: np.ndarray, chunk: int) -> np.ndarray:
    row_e, JE, JK, Y = stats.row_e, stats.JE, stats.JK, stats.Y  # Y: (nE, kmax, nK)
    nE, kmax = stats.Ainv.shape[:2]
    q = len(drop)
    dE = np.zeros((nE, kmax, q))
    de = row_e[drop]
    has = de >= 0
    dE[de[has], :, np.flatnonzero(has)] = JE[drop[has]]
    dK = JK[drop].T.toarray()  # (nK, q)
    nK = stats.Qkk.shape[0]
    Yf = Y.reshape(nE * kmax, nK)
    XK = stats.Qkk @ (dK - Yf.T @ dE.reshape(nE * kmax, q))
    XE = stats.Ainv @ dE - (Yf @ XK).reshape(nE, kmax, q)

    # J X = J_E X_E + J_K X_K with J_E as a sparse matrix over the eliminated blocks' (padded) columns
    r_e = np.flatnonzero(row_e >= 0)
    c_e = (row_e[r_e, None] * kmax + np.arange(kmax)).ravel()
    JEs = sp.csr_matrix((JE[r_e].ravel(), (np.repeat(r_e, kmax), c_e)), shape=(len(row_e), nE * kmax))
    rows = np.flatnonzero(keep)
    X = np.vstack([XE.reshape(nE * kmax, q), XK])
    J = sp.hstack([JEs, JK], format="csr")
    U = J[rows] @ X
    M = np.eye(q) - J[drop] @ X  # I − D X
    return stats.h[rows] + np.einsum("rq,rq->r", U @ np.linalg.inv(M), U)


#: odd 64-bit multipliers hashing a row's column indices (grouping rows by their columns)
_HASH = np.random.default_rng(12345).integers(1, 2**62, size=64, dtype=np.uint64) * np.uint64(2) + np.uint64(1)


def _row_quadratic_forms(J: sp.csr_matrix, Q: np.ndarray, chunk: int = 4096, dense_from: int = 32) -> np.ndarray:
    """diag(J Q Jᵀ) of a sparse J: rows with few non-zeros padded to their largest count and gathered from Q;
    rows with ``dense_from`` or more (a prior over many poses) as dense products."""
    n = J.shape[0]
    out = np.zeros(n)
    nnz = np.diff(J.indptr)
    wide = np.flatnonzero(nnz >= dense_from)
    for s0 in range(0, len(wide), 256):
        rr = wide[s0 : s0 + 256]
        G = J[rr].toarray()
        out[rr] = np.einsum("ra,ra->r", G @ Q, G)
    if len(wide):
        narrow = np.flatnonzero(nnz < dense_from)
        out[narrow] = _row_quadratic_forms(J[narrow], Q, chunk, dense_from)
        return out
    L = int(nnz.max()) if n else 0
    if L == 0:
        return out
    pos = np.arange(J.nnz) - np.repeat(J.indptr[:-1], nnz)  # position of each non-zero within its row
    rows = np.repeat(np.arange(n), nnz)
    C = np.zeros((n, L), dtype=np.int64)
    V = np.zeros((n, L))
    C[rows, pos] = J.indices
    V[rows, pos] = J.data
    # Rows with the same columns (one point and one camera: every measurement of that pair) share Q's sub-block.
    # Rows are grouped by a hash of their columns, checked to be exact.
    key = (C.astype(np.uint64) * _HASH[:L]).sum(axis=1) if L <= len(_HASH) else np.arange(n, dtype=np.uint64)
    _, first, inv = np.unique(key, return_index=True, return_inverse=True)
    inv = inv.ravel()
    if len(first) <= n // 8 and np.array_equal(C, C[first[inv]]):
        uniq = C[first]
        Qu = Q[uniq[:, :, None], uniq[:, None, :]]  # (groups, L, L)
        for s0 in range(0, n, chunk):
            g, v = inv[s0 : s0 + chunk], V[s0 : s0 + chunk]
            out[s0 : s0 + chunk] = np.einsum("ra,rab,rb->r", v, Qu[g], v)
        return out
    for s0 in range(0, n, chunk):
        c, v = C[s0 : s0 + chunk], V[s0 : s0 + chunk]
        out[s0 : s0 + chunk] = np.einsum("ra,rab,rb->r", v, Q[c[:, :, None], c[:, None, :]], v)
    return out
