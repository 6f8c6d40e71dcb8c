"""`mmsba resect` end to end on a small simulated survey, and `mmsba nav --pose-updates` refusing a bad
poses.csv with exit 2 naming the file and line."""

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from mmsba.io.poses import read_poses
from mmsba.io.project import load_project

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent
DATA = next((p for p in (ROOT.parent / "shared" / "data" / "rtklibexplorer_drive_0708",
                         ROOT.parent.parent / "shared" / "data" / "rtklibexplorer_drive_0708")
             if (p / "imu_1934.csv.tag").exists()), None)


@pytest.fixture(scope="module")
def resected(tmp_path_factory):
    out = tmp_path_factory.mktemp("resect")
    r = runner.invoke(app, ["simulate", "--scenario", "survey", "--seed", "4", "--indoor-minutes", "0",
                            "--exposure-interval", "6", "--out", str(out / "sim")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["resect", str(out / "sim" / "project"), "--calibration",
                            str(out / "sim" / "truth" / "calibration.json"), "--cameras",
                            str(out / "sim" / "truth" / "cameras.json"), "--out", str(out / "fb" / "poses.csv")])
    assert r.exit_code == 0, r.output
    return out


def test_resect_writes_poses_rejections_summary_and_provenance(resected):
    fb = resected / "fb"
    for name in ("poses.csv", "poses_rejections.csv", "poses.json", "poses.md", "run.json"):
        assert (fb / name).is_file(), name
    s = json.loads((fb / "poses.json").read_text())
    assert s["counts"]["resected"] >= 5
    assert json.loads((fb / "run.json").read_text())["command"] == "resect"
    p = load_project(resected / "sim" / "project")
    t = read_poses(fb / "poses.csv", p.images)
    assert len(t) == s["counts"]["resected"]


def test_resect_bad_calibration_exits_2(resected, tmp_path):
    bad = tmp_path / "calibration.json"
    bad.write_text("{not json")
    r = runner.invoke(app, ["resect", str(resected / "sim" / "project"), "--calibration", str(bad),
                            "--out", str(tmp_path / "p.csv")])
    assert r.exit_code == 2 and "calibration.json" in r.output


@pytest.mark.skipif(DATA is None, reason="../shared/data/rtklibexplorer_drive_0708 not present")
def test_nav_refuses_a_bad_poses_csv_with_exit_2_naming_file_and_line(resected, tmp_path):
    lines = (resected / "fb" / "poses.csv").read_text().splitlines()
    head = lines[0].split(",")
    row = lines[1].split(",")
    row[head.index("time")] = "1.0"  # the simulated survey's times are not in the real drive's IMU span
    bad = tmp_path / "bad_poses.csv"
    bad.write_text("\n".join([lines[0], ",".join(row)]) + "\n")
    r = runner.invoke(app, ["nav", "--imu", str(DATA / "imu_1934.csv"), "--gnss", str(DATA / "gnss_1934_sf.pos"),
                            "--config", str(ROOT / "benchmarks" / "configs" / "rtklibexplorer_drive_0708.toml"),
                            "--out", str(tmp_path / "trajectory.csv"), "--pose-updates", str(bad)])
    assert r.exit_code == 2, r.output
    assert "bad_poses.csv" in r.output and "line 2" in r.output and "outside" in r.output
