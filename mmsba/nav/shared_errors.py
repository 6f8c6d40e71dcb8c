"""Errors shared by many pose updates (control-point survey, calibration), carried exactly by the filter
and smoother as a bias-separated (two-stage) estimator.

A pose update's error (estimate − truth, ECEF [δr, ψ]) is ``m_i = v_i + G_i a`` with ``v_i`` independent
(covariance R_i) and ``a`` shared (prior Σ, :mod:`mmsba.io.poses_shared`). The filter runs on ``R_i``
alone, as if ``a`` were zero, and tracks the sensitivity ``N_k = d(error of its state)/da`` (n × m):

    propagation  N⁻_{k+1} = Φ_k N⁺_k;   any update (gain K, Jacobian H)  D = H N⁻ − G,  N⁺ = N⁻ − K D,

where G is the update's sensitivity (zero for GNSS, ZUPT, NHC). Its innovations are then
``ν = ν̃ + D a`` with ν̃ white of covariance S (the filter's), which gives the information about ``a``:
``Λ = Σ⁻¹ + Σ_k Dᵀ S⁻¹ D``, ``b = Σ_k Dᵀ S⁻¹ ν``. The smoother's sensitivity is the RTS recursion of N,
``Ns_k = N⁺_k + A_k (Ns_{k+1} − Φ_k N⁺_k)``, computed in the equivalent d-form ``Ns_k = N⁺_k − Dd_k``,
``Dd_k = A_k (Dd_{k+1} + K D at epoch k+1)`` (only the updates' K, D and the pose rows of N⁺ are kept),
so its error is ``ε̃_k + Ns_k a`` with ε̃ the known-``a``
smoother's error (covariance and chain as usual) and independent of ``a`` and of the data's
information about it.

``a = [a_X, a_c]``: the control-point errors a_X are *estimated*, ``â_X = Λ_XX⁻¹ b_X`` (taking a_c as
zero), and the smoothed trajectory is corrected by ``− Ns_X â_X``; the calibration errors a_c are
*considered* (not estimated: DG uses the same calibration and takes the cross-covariance). With
``Q = Λ_XX⁻¹ Λ_Xc`` the corrected error is exactly

    e_k = ε̃_k + Ns_X,k z + (Ns_c,k − Ns_X,k Q) a_c,    z ~ N(0, Λ_XX⁻¹) independent of a_c ~ N(0, Σ_c),

so the shared part of the pose error is ``S_k θ`` with ``θ = [z, a_c]``, ``Cov θ = blockdiag(Λ_XX⁻¹, Σ_c)``.
The forward (filtered) solution is not corrected; its error is ``ε̃⁺_k + N⁺_k a``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

POSE_ROWS = [0, 1, 2, 6, 7, 8]


@dataclass
class SharedErrors:
    """The shared errors: ``names`` (m,), ``prior`` Σ (m, m), ``estimate`` (m,) bool (True: estimated,
    the control points; False: considered, the calibration) and the calibration values (camera → (6,))
    the poses were made with."""

    names: list[str]
    prior: np.ndarray
    estimate: np.ndarray
    calibration: dict = field(default_factory=dict)

    @property
    def m(self) -> int:
        return len(self.names)


class SharedTracker:
    """Forward side: the sensitivity N (n × m), Λ and b; per epoch the transition Φ, the updates' (K, D)
    (for the smoother's d-form recursion), the pose rows of N⁺ at the ``keep`` epochs and the forward
    solution's added pose covariance N⁺ Σ N⁺ᵀ (6 × 6)."""

    def __init__(self, shared: SharedErrors, n: int, n_epochs: int, keep: np.ndarray | None = None):
        from scipy.sparse import csr_matrix

        self.sh, self.n = shared, n
        m = shared.m
        self.N = np.zeros((n, m))
        self.started = False
        self._wD: list[np.ndarray] = []  # whitened D (L⁻¹ D, S = L Lᵀ) and innovations of every update
        self._wy: list[np.ndarray] = []
        self.prior_sparse = csr_matrix(shared.prior)
        self.Phi = np.zeros((n_epochs, n, n))
        self.updates: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
        self.keep = np.zeros(n_epochs, bool) if keep is None else np.asarray(keep, bool)
        self.rows_at: dict[int, np.ndarray] = {}
        self.forward_add = np.zeros((n_epochs, 6, 6))
        self._e = 0

    def propagate(self, Phi: np.ndarray, e: int) -> None:
        """Φ from epoch e − 1 to e."""
        self.Phi[e - 1] = Phi
        self._e = e
        if self.started:
            self.N = Phi @ self.N

    def D(self, H: np.ndarray, G: np.ndarray | None) -> np.ndarray:
        """The innovation's sensitivity to the shared errors (r, m)."""
        D = H @ self.N if self.started else np.zeros((len(H), self.sh.m))
        return D if G is None else D - G

    def gate_covariance(self, S: np.ndarray, H: np.ndarray, G: np.ndarray | None) -> np.ndarray:
        """The innovation covariance with the shared errors at their prior: S + D Σ Dᵀ."""
        D = self.D(H, G)
        return S + (self.prior_sparse @ D.T).T @ D.T

    def update(self, K: np.ndarray, H: np.ndarray, G: np.ndarray | None, S: np.ndarray, y: np.ndarray) -> None:
        if not self.started and G is None:
            return
        self.started = True
        D = self.D(H, G)
        # Λ and b are summed once in solve(): Σ Dᵀ S⁻¹ D over all updates as one product
        L = np.linalg.cholesky(S)
        self._wD.append(np.linalg.solve(L, D))
        self._wy.append(np.linalg.solve(L, y))
        self.N -= K @ D
        self.updates.setdefault(self._e, []).append((K.copy(), D))

    def end_epoch(self, e: int) -> None:
        if not self.started:
            return
        Nr = self.N[POSE_ROWS]
        self.forward_add[e] = (self.prior_sparse @ Nr.T).T @ Nr.T
        if self.keep[e]:
            self.rows_at[e] = Nr.copy()

    def KD(self, e: int) -> np.ndarray | None:
        """Σ K D of the updates at epoch e (the correction's sensitivity), or None."""
        u = self.updates.get(e)
        if not u:
            return None
        return sum(K @ D for K, D in u)

    def solve(self) -> SharedSolution:
        """â_X, Q and Cov θ from the accumulated information (see the module docstring)."""
        sh = self.sh
        if self._wD:
            wD, wy = np.vstack(self._wD), np.concatenate(self._wy)
            self.info, self.b = wD.T @ wD, wD.T @ wy
        else:
            self.info, self.b = np.zeros((sh.m, sh.m)), np.zeros(sh.m)
        X = np.flatnonzero(sh.estimate)
        c = np.flatnonzero(~sh.estimate)
        prior = sh.prior
        LX = self.info[np.ix_(X, X)] + (np.linalg.inv(prior[np.ix_(X, X)]) if len(X) else np.zeros((0, 0)))
        covX = np.linalg.inv(LX) if len(X) else np.zeros((0, 0))
        covX = 0.5 * (covX + covX.T)
        a_hat = covX @ self.b[X]
        Q = covX @ self.info[np.ix_(X, c)]
        theta_cov = np.zeros((sh.m, sh.m))
        theta_cov[np.ix_(X, X)] = covX
        theta_cov[np.ix_(c, c)] = prior[np.ix_(c, c)]
        return SharedSolution(X, c, a_hat, Q, theta_cov)

    def forward_correction(self, a_full: np.ndarray) -> np.ndarray:
        """N⁺_k a for every epoch (N, n), replaying the forward recursion with a vector."""
        out = np.zeros((len(self.Phi), self.n))
        v = np.zeros(self.n)
        for e in range(1, len(self.Phi)):
            v = self.Phi[e - 1] @ v
            for K, D in self.updates.get(e, ()):
                v = v - K @ (D @ a_full)
            out[e] = v
        return out


@dataclass
class SharedSolution:
    """Column indices of the estimated (X) and considered (c) errors, â_X, Q = Λ_XX⁻¹ Λ_Xc and Cov θ."""

    X: np.ndarray
    c: np.ndarray
    a_hat: np.ndarray
    Q: np.ndarray
    theta_cov: np.ndarray

    def S(self, Ns: np.ndarray) -> np.ndarray:
        """The shared factor S = [Ns_X, Ns_c − Ns_X Q] (rows of Ns, m columns in θ's order = the names')."""
        out = np.empty_like(Ns)
        out[..., self.X] = Ns[..., self.X]
        out[..., self.c] = Ns[..., self.c] - Ns[..., self.X] @ self.Q
        return out

    def correction(self, Ns: np.ndarray) -> np.ndarray:
        """The error-state correction Ns_X â_X that the smoothed state is moved by (subtracted)."""
        return Ns[..., self.X] @ self.a_hat

    def full(self, a_X: np.ndarray) -> np.ndarray:
        """θ-ordered vector with a_X in the estimated slots and zeros elsewhere."""
        out = np.zeros(len(self.X) + len(self.c))
        out[self.X] = a_X
        return out
