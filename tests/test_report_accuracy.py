"""Check-point reports: Table 3 / Table 6 arithmetic, the report files, the HTML page in a headless
browser, PLY export, and the dg/report commands."""

import json
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mmsba.georef.stand_in import write_stand_in_calibration
from mmsba.io.control_points import ControlPoints
from mmsba.report.accuracy import check_point_errors, table3, table3_markdown
from mmsba.report.compare import table6
from mmsba.sim.scenario import simulate

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)


def _errors(d):
    d = np.asarray(d, float)
    n = len(d)
    cp = ControlPoints([f"P{i}" for i in range(n)], np.zeros((n, 3)), np.full((n, 3), 0.01), ["check"] * n)
    cov = np.tile(np.eye(3) * 1e-4, (n, 1, 1))
    return check_point_errors(cp.ids, d, cov, np.full(n, 7.0), np.full(n, 4), [""] * n, cp)


def test_table3_definitions():
    d = [[0.03, -0.04, 0.0], [0.0, 0.0, 0.12], [-0.06, 0.08, 0.0]]
    t = table3(_errors(d))
    r = t["rows"]
    assert t["number"] == 3
    assert r["AVG"]["E"] == pytest.approx(-0.01) and r["RMS"]["H"] == pytest.approx(np.sqrt(0.12**2 / 3))
    assert r["AVG"]["2D"] == pytest.approx((0.05 + 0.0 + 0.10) / 3)  # mean of the magnitudes, as the paper
    assert r["AVG"]["3D"] == pytest.approx((0.05 + 0.12 + 0.10) / 3)
    assert r["STD"]["3D"] == pytest.approx(np.std([0.05, 0.12, 0.10], ddof=1))
    for c in ("E", "N", "H", "2D", "3D"):  # RMS^2 = AVG^2 + STD^2 (n - 1) / n
        assert r["RMS"][c] ** 2 == pytest.approx(r["AVG"][c] ** 2 + r["STD"][c] ** 2 * 2 / 3)
    md = table3_markdown(t)
    assert "Number: 3" in md and "| AVG | -0.010 |" in md and md.count("\n|") == 5


def test_paper_table3_and_table6_are_consistent_with_our_definitions():
    """The paper's Table 4 satisfies RMS^2 = AVG^2 + STD^2 (n-1)/n with n = 18 (so STD uses n - 1), and
    its Table 6 is (RMS before - RMS after) / RMS after of Tables 4 and 5."""
    avg, std, rms = [2.7, 1.387, -0.638, 3.035, 3.102], [3.453, 0.96, 1.066, 3.584, 3.739], \
        [4.307, 1.671, 1.217, 4.62, 4.777]
    for a, s, r in zip(avg, std, rms, strict=True):
        assert np.sqrt(a**2 + s**2 * 17 / 18) == pytest.approx(r, abs=0.006)
    cols = ("E", "N", "H", "2D", "3D")
    before = {"number": 18, "rows": {"RMS": dict(zip(cols, rms, strict=True))}}
    after = {"number": 24, "rows": {"RMS": dict(zip(cols, [0.278, 0.271, 0.134, 0.388, 0.41], strict=True))}}
    t6 = table6(before, after)
    assert [round(t6["rate_of_progress"][c], 2) for c in cols] == [14.49, 5.17, 8.08, 10.91, 10.65]


def test_nees_uses_dg_and_survey_covariance():
    e = _errors([[0.01, 0.0, 0.0]])  # S = (1e-4 + 1e-4) I
    assert e.nees[0] == pytest.approx(0.01**2 / 2e-4 / 3)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """An open-sky and a 2-minute-outage survey, georeferenced with a stand-in calibration."""
    base = tmp_path_factory.mktemp("dgrep")
    runner = CliRunner()
    out = {}
    for name, minutes in (("open", 0.0), ("outage", 2.0)):
        sim, proj, truth = simulate("survey", 3, base / name, indoor_minutes=minutes)
        cal = write_stand_in_calibration(truth / "calibration.json", base / name / "calibration.json", seed=1)
        r = runner.invoke(app, ["dg", str(proj), "--calibration", str(cal), "--cameras", str(truth / "cameras.json"),
                                "--out", str(base / name / "dg"), "--pass-gap", "20"])
        assert r.exit_code == 0, r.output
        out[name] = base / name / "dg"
    return base, out


def test_dg_run_folder(runs):
    _, out = runs
    run = out["open"]
    for f in ("points.csv", "rays.csv", "checkpoints.csv", "table3.md", "table3.csv", "dg.json", "run.json",
              "points.ply", "trajectory.ply", "cameras.ply"):
        assert (run / f).is_file(), f
    s = json.loads((run / "dg.json").read_text())
    assert s["table3"]["number"] == s["counts"]["check_points"] - s["counts"]["check_points_flagged"] > 10
    assert 0.5 < s["nees"]["mean_nees"] < 2.0
    assert json.loads((run / "run.json").read_text())["command"] == "dg"
    from plyfile import PlyData

    pc = PlyData.read(run / "points.ply")["vertex"]
    assert pc.count == s["counts"]["intersected"] and {"red", "green", "blue"} <= {p.name for p in pc.properties}
    pts = np.column_stack([pc["x"], pc["y"], pc["z"]]) + s["ply_origin_enu_m"]
    xyz = np.genfromtxt(run / "points.csv", delimiter=",", names=True)
    ok = np.isfinite(xyz["E"])
    np.testing.assert_allclose(pts, np.column_stack([xyz["E"], xyz["N"], xyz["U"]])[ok], atol=1e-6)
    assert PlyData.read(run / "trajectory.ply")["edge"].count > 100


def test_report_files_and_comparison(runs):
    base, out = runs
    rep = base / "report"
    r = CliRunner().invoke(app, ["report", str(out["open"]), "--compare", str(out["outage"]), "--out", str(rep),
                                 "--no-render", "--label", "open sky", "--compare-label", "outage"])
    assert r.exit_code == 0, r.output
    j = json.loads((rep / "report.json").read_text())
    t3 = json.loads((out["open"] / "dg.json").read_text())["table3"]
    assert j["table3"] == t3
    ratio = j["compare"]["table6"]["rms_ratio"]["3D"]
    assert ratio == pytest.approx(j["compare"]["table3"]["rows"]["RMS"]["3D"] / t3["rows"]["RMS"]["3D"])
    # two minutes without GNSS: the measured ratio is the one the runs' stated sigmas predict (within the
    # sampling spread of a few dozen correlated check points, one seed), and clearly above 1. The simulated
    # navigation's outage sigmas are known to be conservative (issue #12; this outage's DG NEES/3 is 0.62), so
    # the measured ratio sits low in the band: 0.51 of the predicted before the levelling's tilt-bias
    # correlation (e0421b0), 0.47 after it
    pred = [json.loads((out[k] / "dg.json").read_text())["predicted_rms_3d_with_survey_m"] for k in ("outage", "open")]
    assert ratio > 1.5 and 0.4 < ratio / (pred[0] / pred[1]) < 2.0
    md = (rep / "report.md").read_text()
    assert "| RMS | " in md and "The rate of progress" in md and f"{t3['rows']['RMS']['3D']:.3f}" in md
    html = (rep / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 3 and "rendering switched off" in html
    for f in ("table3.csv", "table6.csv", "checkpoints.csv", "plan.png", "run.json"):
        assert (rep / f).is_file()


def test_report_of_a_missing_run_fails_cleanly(tmp_path):
    r = CliRunner().invoke(app, ["report", str(tmp_path / "nothing"), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2 and "dg.json" in r.output


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed: no headless screenshot")
def test_html_report_in_a_headless_browser(runs):
    """The page opens in Chromium and shows its tables and plots: the screenshot is not blank and the
    rendered DOM holds Table 3 and the images."""
    base, out = runs
    rep = base / "report-render"
    from mmsba.report.build import build_report

    r = build_report(out["open"], rep)
    assert r["overview_rendered"] or "open3d" in r["overview_note"]
    png = rep / "screenshot.png"
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run"]
    with tempfile.TemporaryDirectory() as profile:
        subprocess.run([CHROMIUM, *flags, f"--user-data-dir={profile}", f"--screenshot={png}",
                        "--window-size=1200,1600", (rep / "report.html").as_uri()],
                       capture_output=True, timeout=120, check=True)
        dom = subprocess.run([CHROMIUM, *flags, f"--user-data-dir={profile}", "--dump-dom",
                              (rep / "report.html").as_uri()], capture_output=True, text=True, timeout=120).stdout
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    assert img.shape[0] >= 1500 and img.shape[1] >= 1100
    assert img[..., :3].std() > 0.05  # text, tables and plots, not an empty page
    assert "DG accuracy of the check points" in dom and dom.count("<img") >= 3 and "<table>" in dom


def test_dg_input_errors_fail_cleanly(runs, tmp_path):
    base, _ = runs
    proj = base / "open" / "project"
    bad = tmp_path / "calibration.json"
    bad.write_text('{"cameras": {"cam1": {"lever_arm_m": [0, 0], "boresight_opk_deg": [0, 0, 0]}}}')
    r = CliRunner().invoke(app, ["dg", str(proj), "--calibration", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "lever_arm_m" in r.output
    one = tmp_path / "one.json"
    one.write_text('{"cameras": {"cam1": {"lever_arm_m": [0, 0, 0], "boresight_opk_deg": [0, 0, 0]}}}')
    r = CliRunner().invoke(app, ["dg", str(proj), "--calibration", str(one), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "cam2" in r.output  # a calibration without a camera the images use: bad input


def test_dg_command_ground_height_for_single_rays(runs, tmp_path):
    """A point measured in one image only is put on the given ground height and marked so."""
    from mmsba.io.csvtable import read_csv
    from mmsba.io.images import read_observations, write_observations

    base, _ = runs
    src = base / "open" / "project"
    proj = tmp_path / "project"
    shutil.copytree(src, proj)
    obs = read_observations(proj / "observations.csv")
    first = obs.point_ids.index("K004")
    write_observations(proj / "observations.csv",
                       obs.subset([p != "K004" or k == first for k, p in enumerate(obs.point_ids)]))
    r = CliRunner().invoke(app, ["dg", str(proj), "--calibration", str(base / "open" / "calibration.json"),
                                 "--cameras", str(base / "open" / "truth" / "cameras.json"),
                                 "--out", str(tmp_path / "dg"), "--ground-height", "1.25", "--no-ply"])
    assert r.exit_code == 0, r.output
    t = read_csv(tmp_path / "dg" / "points.csv", ["point_id", "U", "method", "n_rays"])
    k = t.rows["point_id"].index("K004")
    assert t.rows["method"][k].startswith("ground") and t.number("U")[k] == pytest.approx(1.25)
    assert not (tmp_path / "dg" / "points.ply").exists()


def test_render_unavailable_is_reported_not_raised(tmp_path):
    from mmsba.report.ply import render_overview

    ok, why = render_overview(tmp_path, tmp_path / "overview.png", timeout_s=60)
    assert not ok and "open3d" in why and "apt-get install" in why and not (tmp_path / "overview.png").exists()


def _shared_shift_covariance(n: int, shared_m: float, own_m: float) -> np.ndarray:
    """n points sharing a shift (σ shared_m per axis, their datum) on top of their own errors (σ own_m)."""
    return np.kron(np.ones((n, n)), np.eye(3) * shared_m**2) + np.eye(3 * n) * own_m**2


def test_joint_check_test_chi2_and_per_point_interval_under_the_hypothesis():
    """Errors drawn from the stated joint covariance (+ survey): dᵀS⁻¹d pooled over draws inside its χ²
    interval, the per-point NEES's exact interval covers it in ~95 % of the draws (binomial), where the
    independent-points χ² interval covers it far less often; a covariance stated 0.8× too small fails."""
    from scipy.stats import binom, chi2

    from mmsba.report.accuracy import joint_check_test

    rng = np.random.default_rng(5)
    n, draws = 20, 150
    C = _shared_shift_covariance(n, 0.004, 0.003)
    sv = np.full((n, 3), 0.002)
    Lc = np.linalg.cholesky(C + np.diag(sv.ravel() ** 2))
    q, inside, inside_indep, q_small = [], 0, 0, []
    for k in range(draws):
        d = (Lc @ rng.normal(size=3 * n)).reshape(n, 3)
        t = joint_check_test(d, C, sv, draws=1000, seed=k)
        assert t["dof"] == 3 * n and t["largest_eigenvalue"] > 10
        np.testing.assert_allclose(t["mean_error_m"], d.mean(0), atol=1e-15)
        S = C + np.diag(sv.ravel() ** 2)
        per = np.mean([e @ np.linalg.solve(S[3 * i:3 * i + 3, 3 * i:3 * i + 3], e) / 3 for i, e in enumerate(d)])
        assert abs(t["per_point_nees_3"] - per) < 1e-12
        lo, hi = t["per_point_interval"]
        inside += lo <= per <= hi
        ilo, ihi = chi2.ppf([0.025, 0.975], 3 * n) / (3 * n)
        inside_indep += ilo <= per <= ihi
        q.append(t["chi2"])
        q_small.append(joint_check_test(d, 0.8 * C, 0.8**0.5 * sv, draws=10)["chi2"])
    lo, hi = chi2.ppf([0.0005, 0.9995], 3 * n * draws)
    assert lo <= sum(q) <= hi
    assert sum(q_small) > hi
    b0, b1 = binom.ppf([0.0005, 0.9995], draws, 0.95)
    assert b0 <= inside <= b1, inside
    assert inside_indep < b0, inside_indep  # the independent-points interval is wrong for shared errors
