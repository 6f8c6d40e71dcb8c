"""Check-point accuracy: DG minus surveyed coordinates and the paper's Table 3 statistics.

Errors are ``DG - surveyed`` in the mapping frame (E, N, H = ENU, m). Table 3 (Chu & Chiang):
``Number`` of check points; rows AVG, STD, RMS; columns E, N, H, 2D, 3D. For E, N, H the rows are the
mean, the sample standard deviation (n - 1) and the root mean square of the signed errors. For 2D and
3D, as in the paper, they are the same statistics of the error *magnitudes*
``sqrt(dE² + dN²)`` and ``sqrt(dE² + dN² + dH²)`` (so AVG is the mean magnitude, and
RMS² = AVG² + STD² (n - 1) / n in every column).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mmsba.io.control_points import ControlPoints

COLUMNS = ("E", "N", "H", "2D", "3D")
ROWS = ("AVG", "STD", "RMS")


@dataclass
class CheckPointErrors:
    """Per check point (n): id, DG minus surveyed (n, 3) m, 2D and 3D magnitudes (m), object distance
    (mean ray range, m), ray count, flag, DG and survey sigmas (n, 3) m, and the normalized squared
    error ``e^T S^-1 e / 3`` with ``S`` = DG covariance + survey covariance (expectation 1 when the
    sigmas are right)."""

    ids: list[str]
    d: np.ndarray
    object_distance: np.ndarray
    n_rays: np.ndarray
    nees: np.ndarray
    flag: list[str]
    sigma_dg: np.ndarray
    sigma_survey: np.ndarray

    @property
    def d2(self) -> np.ndarray:
        return np.hypot(self.d[:, 0], self.d[:, 1])

    @property
    def d3(self) -> np.ndarray:
        return np.linalg.norm(self.d, axis=1)

    def __len__(self) -> int:
        return len(self.ids)

    def subset(self, mask) -> CheckPointErrors:
        idx = np.flatnonzero(mask)
        return CheckPointErrors([self.ids[i] for i in idx], self.d[idx], self.object_distance[idx],
                                self.n_rays[idx], self.nees[idx], [self.flag[i] for i in idx], self.sigma_dg[idx],
                                self.sigma_survey[idx])


def check_point_errors(point_ids: Sequence[str], xyz: np.ndarray, cov: np.ndarray, object_distance: np.ndarray,
                       n_rays: np.ndarray, flag: Sequence[str], surveyed: ControlPoints,
                       roles: Sequence[str] = ("check",)) -> CheckPointErrors:
    """Compare georeferenced points (mapping frame, m; covariances m²) with the surveyed points of the
    given roles that were georeferenced (finite coordinates)."""
    idx = {p: i for i, p in enumerate(point_ids)}
    keep = [(j, idx[p]) for j, p in enumerate(surveyed.ids)
            if surveyed.role[j] in roles and p in idx and np.isfinite(xyz[idx[p]]).all()]
    js = np.array([j for j, _ in keep], int)
    ks = np.array([k for _, k in keep], int)
    cov = np.asarray(cov, float).reshape(-1, 3, 3)
    d = xyz[ks] - surveyed.xyz[js]
    S = cov[ks] + np.einsum("ni,ij->nij", surveyed.sigma[js] ** 2, np.eye(3))
    nees = np.array([e @ np.linalg.solve(s, e) / 3 if np.isfinite(s).all() else np.nan
                     for e, s in zip(d, S, strict=True)])
    return CheckPointErrors([surveyed.ids[j] for j in js], d.reshape(-1, 3), np.asarray(object_distance)[ks],
                            np.asarray(n_rays)[ks], nees, [flag[k] for k in ks],
                            np.sqrt(np.einsum("nii->ni", cov[ks])).reshape(-1, 3), surveyed.sigma[js].reshape(-1, 3))


def table3(errors: CheckPointErrors) -> dict:
    """The paper's Table 3: ``{"number": n, "rows": {"AVG": {"E": .., ...}, "STD": .., "RMS": ..}}`` (m).

    A statistic that cannot be formed is None (no check points: every value; one: the STD row), never NaN."""
    return table3_of(errors.d)


def table3_of(d: np.ndarray) -> dict:
    """:func:`table3` of DG-minus-surveyed errors ``d`` (n, 3) m (E, N, H)."""
    d = np.asarray(d, float).reshape(-1, 3)
    cols = {"E": d[:, 0], "N": d[:, 1], "H": d[:, 2], "2D": np.hypot(d[:, 0], d[:, 1]), "3D": np.linalg.norm(d, axis=1)}
    n = len(d)
    rows: dict[str, dict[str, float | None]] = {r: {} for r in ROWS}
    for c, v in cols.items():
        rows["AVG"][c] = float(np.mean(v)) if n else None
        rows["STD"][c] = float(np.std(v, ddof=1)) if n > 1 else None
        rows["RMS"][c] = float(np.sqrt(np.mean(v**2))) if n else None
    return {"number": n, "unit": "m", "rows": rows}


def _cell(v: float | None, decimals: int) -> str:
    return "—" if v is None else f"{v:.{decimals}f}"


def table3_markdown(t: dict, title: str = "DG accuracy of the check points", decimals: int = 3) -> str:
    """Table 3 as Markdown: a title line with Number, then AVG/STD/RMS by E, N, H, 2D, 3D (metres);
    without check points one line that says so instead of a table of blanks."""
    if not t["number"]:
        return f"**{title}** — no check points: nothing to compare with surveyed coordinates\n"
    lines = [f"**{title}** — Number: {t['number']}", "", "| (meter) | " + " | ".join(COLUMNS) + " |",
             "|---|" + "---:|" * len(COLUMNS)]
    for r in ROWS:
        lines.append(f"| {r} | " + " | ".join(_cell(t["rows"][r][c], decimals) for c in COLUMNS) + " |")
    if t["number"] == 1:
        lines.append("\n(one check point: no STD)")
    return "\n".join(lines) + "\n"


def table3_csv_columns(t: dict) -> dict[str, list]:
    """Table 3 as CSV columns (``row, number, E, N, H, 2D, 3D``) for :func:`mmsba.io.csvtable.write_csv`."""
    cols: dict[str, list] = {"row": list(ROWS), "number": [t["number"]] * len(ROWS)}
    for c in COLUMNS:
        cols[c] = [np.nan if t["rows"][r][c] is None else t["rows"][r][c] for r in ROWS]  # absent: empty cell
    return cols


def nees_summary(errors: CheckPointErrors, alpha: float = 0.01) -> dict:
    """Mean normalized squared error and its chi-square acceptance interval for independent points
    (``3 n * mean ~ chi2(3 n)``); the interval is only a guide when errors correlate between points."""
    from scipy.stats import chi2

    v = errors.nees[np.isfinite(errors.nees)]
    n = len(v)
    if not n:
        return {"mean_nees": None, "median_nees": None, "number": 0, "interval_independent": None, "alpha": alpha}
    lo = chi2.ppf(alpha / 2, 3 * n) / (3 * n)
    hi = chi2.ppf(1 - alpha / 2, 3 * n) / (3 * n)
    return {"mean_nees": float(np.mean(v)), "median_nees": float(np.median(v)), "number": n,
            "interval_independent": [float(lo), float(hi)], "alpha": alpha}


def joint_check_test(d: np.ndarray, cov: np.ndarray, survey_sigma: np.ndarray | None = None, alpha: float = 0.05,
                     draws: int = 4000, seed: int = 0) -> dict:
    """Check-point errors ``d`` (n, 3) m against their **joint** covariance ``cov`` (3n × 3n, m²: an adjustment
    correlates its points through the poses they share) plus the survey's (n, 3) sigmas (independent).

    - ``chi2``: dᵀ S⁻¹ d, χ²(3n) when S is right (``interval``: its 1 − alpha interval per dof, ``p_value``);
    - ``mean_error_m`` / ``mean_sigma_m`` / ``mean_nees_3``: the mean error of the check points (a shared
      shift: the datum) with its sigma from S, and its NEES/3 (χ²(3)/3);
    - ``per_point_interval``: the 1 − alpha interval of the mean per-point NEES/3 (the statistic that
      ignores the correlation) under the same hypothesis: a weighted sum of χ²(1), weights the eigenvalues
      of S normalised by its 3 × 3 diagonal blocks (Monte Carlo, ``draws``); the independent-points χ²
      interval is too narrow when the points share errors (``largest_eigenvalue`` ≫ 1)."""
    from scipy.stats import chi2

    d = np.asarray(d, float).reshape(-1, 3)
    n = len(d)
    S = np.array(cov, float).reshape(3 * n, 3 * n)
    if survey_sigma is not None:
        S[np.diag_indices(3 * n)] += np.asarray(survey_sigma, float).reshape(-1) ** 2
    S = 0.5 * (S + S.T)
    v = d.reshape(-1)
    L = np.zeros_like(S)
    for i in range(n):
        b = slice(3 * i, 3 * i + 3)
        L[b, b] = np.linalg.inv(np.linalg.cholesky(S[b, b]))
    lam = np.linalg.eigvalsh(L @ S @ L.T)
    sims = np.random.default_rng(seed).chisquare(1, (draws, 3 * n)) @ lam / (3 * n)
    A = np.tile(np.eye(3), n) / n
    m = A @ v
    Sm = A @ S @ A.T
    q = float(v @ np.linalg.solve(S, v))
    per = float(np.mean(np.sum((L @ v).reshape(-1, 3) ** 2, axis=1)) / 3)
    return {"number": n, "chi2": q, "dof": 3 * n, "nees_per_dof": q / (3 * n),
            "interval": (chi2.ppf([alpha / 2, 1 - alpha / 2], 3 * n) / (3 * n)).tolist(),
            "p_value": float(chi2.sf(q, 3 * n)), "alpha": alpha,
            "mean_error_m": m.tolist(), "mean_sigma_m": np.sqrt(np.diag(Sm)).tolist(),
            "mean_nees_3": float(m @ np.linalg.solve(Sm, m) / 3),
            "per_point_nees_3": per, "per_point_interval": np.quantile(sims, [alpha / 2, 1 - alpha / 2]).tolist(),
            "largest_eigenvalue": float(lam.max()), "eigenvalues": lam.tolist()}


def joint_check_markdown(t: dict | None) -> list[str]:
    """Markdown lines of :func:`joint_check_test` (none without check points or statistics)."""
    if not t:
        return []
    lo, hi = t["interval"]
    plo, phi = t["per_point_interval"]
    m, s = np.asarray(t["mean_error_m"]), np.asarray(t["mean_sigma_m"])
    verdict = "passes" if lo <= t["nees_per_dof"] <= hi else "**fails**"
    return ["## Check points against their joint covariance", "",
            f"The adjustment correlates the check points through the poses they share, so their errors are tested "
            f"together: χ² = {t['chi2']:.1f} with {t['dof']} degrees of freedom, {t['nees_per_dof']:.2f} per dof "
            f"against the {100 * (1 - t['alpha']):.0f} % interval [{lo:.2f}, {hi:.2f}]: the test {verdict} "
            f"(p = {t['p_value']:.3g}).", "",
            f"Mean error (E, N, H): {m[0]:+.4f} ± {s[0]:.4f}, {m[1]:+.4f} ± {s[1]:.4f}, {m[2]:+.4f} ± {s[2]:.4f} m "
            f"(NEES/3 {t['mean_nees_3']:.2f}). The mean per-point NEES/3 ({t['per_point_nees_3']:.2f}) has the "
            f"interval [{plo:.2f}, {phi:.2f}] here, not the independent points' one.", ""]


def predicted_calibration_sigma(calibration, distances_m: Sequence[float]) -> dict:
    """Predicted 3D sigma (m) that the calibration's lever-arm/boresight uncertainty alone gives a
    point on a camera's optical axis at each object distance (m), per camera and their RMS.

    ``X_body = lever + d * u`` with ``u`` the optical axis in the body frame; ``Sigma = J C J^T`` with
    ``J = [I, -d [u]x] dq/dp`` over calibration.json's 6x6 covariance ``C`` (m, rad). This is the
    paper's "0.18 deg causes about 6 cm for 20 m objects" made per camera and per axis.
    """
    from mmsba.geometry.rigid import calibration_jacobian
    from mmsba.geometry.rotations import skew

    out: dict = {"distance_m": [float(d) for d in distances_m], "per_camera": {}}
    for cid, c in calibration.cameras.items():
        if c.covariance is None:
            continue
        Jc = calibration_jacobian(c.body_from_cam)  # d[dtheta_body, dlever] / d[params]
        u = c.body_from_cam.R[:, 2]
        sig = []
        for d in distances_m:
            J = np.hstack([-skew(d * u), np.eye(3)]) @ Jc
            sig.append(float(np.sqrt(np.trace(J @ c.covariance @ J.T))))
        out["per_camera"][cid] = sig
    if out["per_camera"]:
        v = np.array(list(out["per_camera"].values()))
        out["rms"] = np.sqrt(np.mean(v**2, axis=0)).tolist()
    return out
