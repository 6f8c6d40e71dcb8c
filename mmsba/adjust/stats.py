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

from mmsba.adjust.degenerate import check_blocks, conditioned_inverse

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


def sigma0(e: np.ndarray, n_unknowns: int) -> tuple[float, int]:
    """A-posteriori σ0 of whitened residuals ``e`` and the redundancy (rows − unknowns; full rank)."""
    red = len(e) - n_unknowns
    return (float(np.sqrt(e @ e / red)) if red > 0 else float("nan")), red


def w_tests(e: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Baarda's w = e / √r and the redundancy numbers r = 1 − h of whitened residuals."""
    r = np.clip(1.0 - h, 1e-12, None)
    return e / np.sqrt(r), r


def block_stats(problem: pyceres.Problem, blocks: list[Block], residual_blocks: list, eliminate: str = "auto",
                chunk: int = 4096, label: Callable[[str, int], str] | None = None,
                component: Callable[[str, int, int], str] | None = None, what: str = "adjustment") -> BlockStats:
    """Statistics of the variable ``blocks`` over ``residual_blocks``, eliminating the points or the poses
    ("auto": the cheaper of those allowed: a kind is allowed when no residual row touches two of its blocks).

    Singular or numerically singular normal equations are refused
    (:class:`mmsba.adjust.degenerate.DegenerateAdjustmentError`), naming the blocks by ``label(kind, id)`` and
    the columns by ``component(kind, id, offset)``; ``what`` names the adjustment."""
    label = label or (lambda kind, key: f"{kind} {key}")
    component = component or (lambda kind, key, off: f"{label(kind, key)} ({off})")
    sizes = [problem.parameter_block_tangent_size(b) for _, _, b in blocks]
    starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    n_cols = int(starts[-1])
    eo = pyceres.EvaluateOptions()
    eo.set_parameter_blocks([b for _, _, b in blocks])
    eo.set_residual_blocks(residual_blocks)
    crs = problem.evaluate_jacobian(eo)
    rows, cols, vals = (np.asarray(x) for x in crs.to_tuple())
    n_rows = crs.num_rows
    col_block = np.repeat(np.arange(len(blocks)), sizes)
    kinds = np.array([k for k, _, _ in blocks])

    def allowed(kind: str) -> bool:  # no row with entries in two blocks of the kind (CRS: rows in order)
        m = kinds[col_block[cols]] == kind
        r, b = rows[m], col_block[cols[m]]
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
    is_e_block = kinds == ekind
    e_index = np.cumsum(is_e_block) - 1  # block -> eliminated index
    kept_cols = np.flatnonzero(~is_e_block[col_block])
    k_of_col = np.full(n_cols, -1, dtype=np.int64)
    k_of_col[kept_cols] = np.arange(len(kept_cols))
    nK = len(kept_cols)
    nE = int(is_e_block.sum())
    in_e = is_e_block[col_block[cols]]
    # Eliminated part: per row its block and (padded) values.
    row_e = np.full(n_rows, -1, dtype=np.int64)
    row_e[rows[in_e]] = e_index[col_block[cols[in_e]]]
    JE = np.zeros((n_rows, kmax))
    JE[rows[in_e], col_off[cols[in_e]]] = vals[in_e]
    JK = sp.csr_matrix((vals[~in_e], (rows[~in_e], k_of_col[cols[~in_e]])), shape=(n_rows, nK))
    has_e = row_e >= 0
    A = np.zeros((nE, kmax, kmax))
    np.add.at(A, row_e[has_e], JE[has_e, :, None] * JE[has_e, None, :])
    e_sizes = np.array([s for (k, _, _), s in zip(blocks, sizes, strict=True) if k == ekind], dtype=np.int64)
    pad = np.arange(kmax)[None, :] >= e_sizes[:, None]  # (nE, kmax) padded axes
    A[pad, :] = 0.0
    A[np.broadcast_to(pad[:, :, None], A.shape) & np.broadcast_to(pad[:, None, :], A.shape)] = 0.0
    ii, jj = np.nonzero(pad)
    A[ii, jj, jj] = 1.0
    check_blocks(A, [label(k, key) for k, key, _ in blocks if k == ekind], what)
    Ainv = np.linalg.inv(A) if nE else A
    Ainv[ii, jj, :] = 0.0
    Ainv[ii, :, jj] = 0.0
    JEbig = sp.csr_matrix(
        (
            JE[has_e].ravel(),
            (np.repeat(np.flatnonzero(has_e), kmax), (row_e[has_e][:, None] * kmax + np.arange(kmax)).ravel()),
        ),
        shape=(n_rows, nE * kmax),
    )
    B = np.asarray((JEbig.T @ JK).todense()).reshape(nE, kmax, nK)
    Y = np.einsum("eij,ejm->eim", Ainv, B)
    S = np.asarray((JK.T @ JK).todense()) - B.reshape(-1, nK).T @ Y.reshape(-1, nK)
    S = 0.5 * (S + S.T)
    col_labels = [component(blocks[col_block[j]][0], blocks[col_block[j]][1], int(col_off[j])) for j in kept_cols]
    Qkk = conditioned_inverse(S, col_labels, what)
    # Hat diagonal per row r (eliminated block e): J_E A⁻¹ J_Eᵀ + g Qkk gᵀ with g = J_E Y_e − J_K, expanded as
    # J_E P_e J_Eᵀ − 2 J_E Z_e J_Kᵀ + J_K Qkk J_Kᵀ (Z_e = Y_e Qkk): one BLAS product for Z, then per row only
    # the few non-zeros of J_E (≤ 6) and J_K (its point or pose and its camera).
    Z = (Y.reshape(-1, nK) @ Qkk).reshape(nE, kmax, nK)
    P = np.einsum("eim,ejm->eij", Z, Y)
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    e_of = np.maximum(row_e, 0)
    h = np.einsum("ri,rij,rj->r", JE, Ainv[e_of] + P[e_of], JE) if nE else np.zeros(n_rows)
    JK.sort_indices()
    row_of_nz = np.repeat(np.arange(n_rows), np.diff(JK.indptr))
    if nE:
        t2 = np.einsum("ni,ni->n", JE[row_of_nz], Z[e_of[row_of_nz], :, JK.indices])
        h -= 2.0 * np.bincount(row_of_nz, weights=JK.data * t2, minlength=n_rows)
    h += _row_quadratic_forms(JK, Qkk, chunk)
    kept, elim, elim_size = {}, {}, {}
    for b, ((kind, key, _), size) in enumerate(zip(blocks, sizes, strict=True)):
        if is_e_block[b]:
            elim[(kind, key)] = int(e_index[b])
            elim_size[(kind, key)] = size
        else:
            k0 = int(k_of_col[starts[b]])
            kept[(kind, key)] = slice(k0, k0 + size)
    return BlockStats(h, n_cols, "points" if ekind == "point" else "poses", Qkk, kept, elim, elim_size, Ainv, P, Y)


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
    for s0 in range(0, n, chunk):
        c, v = C[s0 : s0 + chunk], V[s0 : s0 + chunk]
        out[s0 : s0 + chunk] = np.einsum("ra,rab,rb->r", v, Q[c[:, :, None], c[:, None, :]], v)
    return out
