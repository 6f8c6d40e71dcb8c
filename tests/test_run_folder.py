"""Whole-run atomic output (mmsba.io.run_folder) for every command that writes a run: a failed or
interrupted run leaves the previous result byte for byte and nothing that looks complete; an --out that
is not a run folder is refused (exit 2, naming it); an unusable --out is found before any work. And the
fresh machine: no open3d needed for DG, PLYs and reports.

Permissions: the tests run as root, for whom chmod does not stop writing, so an unwritable parent is
made as a path under a regular file (``file.txt/sub``: mkdir fails with ENOTDIR for root too); the
chmod variant runs only when not root.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mmsba.io.atomic import write_json, write_text
from mmsba.io.run_folder import MANIFEST, OutputFolderError, staged_files, staged_run_folder
from mmsba.provenance import record_run

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` (hidden ones too) with its bytes."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def leftovers(out: Path) -> list[str]:
    """Staging or set-aside folders of ``out`` in its parent."""
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


def previous_run(out: Path) -> dict[str, bytes]:
    """A complete earlier run folder at ``out`` (two files and a manifest); returns its snapshot."""
    with staged_run_folder(out) as tmp:
        write_text(tmp / "result.md", "previous result\n")
        write_text(tmp / "sub" / "table.csv", "a,b\n1,2\n")
        record_run(tmp, "previous", {})
    return snapshot(out)


def assert_untouched(out: Path, before: dict[str, bytes]) -> None:
    assert snapshot(out) == before
    assert leftovers(out) == []


# --- the library module ---------------------------------------------------------------------------

def test_complete_run_replaces_the_previous_and_lists_its_files(tmp_path):
    out = tmp_path / "run"
    previous_run(out)
    with staged_run_folder(out) as tmp:
        assert tmp.parent == out.parent and tmp.name.startswith(".run.partial-")
        assert (out / "result.md").read_text() == "previous result\n"  # readable while the new one is staged
        write_text(tmp / "new.txt", "new\n")
        record_run(tmp, "new", {})
    assert sorted(snapshot(out)) == ["new.txt", MANIFEST] and leftovers(out) == []
    m = json.loads((out / MANIFEST).read_text())
    assert m["command"] == "new" and m["complete"] is True
    import hashlib

    assert m["files"] == [{"path": "new.txt", "bytes": 4, "sha256": hashlib.sha256(b"new\n").hexdigest()}]
    assert oct(out.stat().st_mode & 0o777) == oct(0o777 & ~_umask())  # not mkdtemp's 0700


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


@pytest.mark.parametrize("exc", [RuntimeError("failed"), KeyboardInterrupt()])
def test_failed_or_interrupted_run_keeps_the_previous(tmp_path, exc):
    out = tmp_path / "run"
    before = previous_run(out)
    with pytest.raises(type(exc)) as e:
        with staged_run_folder(out) as tmp:
            write_text(tmp / "result.md", "half of a new result\n")
            raise exc
    assert_untouched(out, before)
    assert e.value.__notes__ == [f"{out} left as it was (previous run kept)"]


def test_failed_first_run_leaves_nothing(tmp_path):
    out = tmp_path / "a" / "b" / "run"
    with pytest.raises(KeyboardInterrupt) as e:
        with staged_run_folder(out) as tmp:
            write_text(tmp / "x.txt", "x")
            raise KeyboardInterrupt
    assert not (tmp_path / "a").exists()  # the parents it made are gone too
    assert e.value.__notes__ == [f"nothing written to {out}"]


def test_refuses_a_folder_that_is_not_a_run(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    entered = []
    with pytest.raises(OutputFolderError, match="no run.json: not an mmsba run folder") as e:
        with staged_run_folder(out):
            entered.append(True)
    assert not entered and str(out) in str(e.value)
    assert snapshot(out) == {"notes.txt": b"mine"} and leftovers(out) == []


def test_refuses_a_run_folder_holding_files_it_did_not_write(tmp_path):
    out = tmp_path / "run"
    previous_run(out)
    (out / "sub" / "mine.txt").write_text("mine")
    with pytest.raises(OutputFolderError, match="does not list .e.g. sub/mine.txt"):
        with staged_run_folder(out):
            pass
    assert (out / "sub" / "mine.txt").is_file()


def test_refuses_an_out_holding_an_input_folder_but_reads_input_files_of_the_previous_run(tmp_path):
    out = tmp_path / "run"
    previous_run(out)
    with pytest.raises(OutputFolderError, match="holds the input folder"):
        with staged_run_folder(out, inputs=[out / "sub"]):
            pass
    with staged_run_folder(out, inputs=[out / "result.md"]) as tmp:  # e.g. boresight --eop ba/eop.csv --out ba
        write_text(tmp / "result.md", (out / "result.md").read_text().upper())
    assert (out / "result.md").read_text() == "PREVIOUS RESULT\n"


@pytest.mark.parametrize("where", ["under_a_file", "a_file", "a_symlink"])
def test_unusable_out_is_refused_before_any_work(tmp_path, where):
    (tmp_path / "file.txt").write_text("x")
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    out = {"under_a_file": tmp_path / "file.txt" / "sub", "a_file": tmp_path / "file.txt",
           "a_symlink": tmp_path / "link"}[where]
    entered = []
    with pytest.raises(OutputFolderError) as e:
        with staged_run_folder(out):
            entered.append(True)
    assert not entered and str(out) in str(e.value)
    assert (tmp_path / "file.txt").read_text() == "x"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_parent_is_refused_before_any_work(tmp_path):
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o500)
    try:
        with pytest.raises(OutputFolderError, match="cannot write into"):
            with staged_run_folder(parent / "run"):
                pytest.fail("entered")
    finally:
        parent.chmod(0o700)


def test_paths_written_while_staged_name_the_final_place(tmp_path):
    """Nested runs (as in the demo): JSON and text written inside name the folders as they end up."""
    out = tmp_path / "demo"
    with staged_run_folder(out) as tmp:
        with staged_run_folder(tmp / "inner") as inner:
            write_json(inner / "a.json", {"file": str(inner / "x.csv"), "list": [inner / "y.csv"]})
            write_text(inner / "a.md", f"see {inner / 'x.csv'}\n")
            record_run(inner, "inner", {"project": str(tmp / "project")})
    a = json.loads((out / "inner" / "a.json").read_text())
    assert a == {"file": str(out / "inner" / "x.csv"), "list": [str(out / "inner" / "y.csv")]}
    assert (out / "inner" / "a.md").read_text() == f"see {out / 'inner' / 'x.csv'}\n"
    assert json.loads((out / "inner" / MANIFEST).read_text())["options"]["project"] == str(out / "project")
    listed = [f["path"] for f in json.loads((out / MANIFEST).read_text())["files"]]
    assert listed == ["inner/a.json", "inner/a.md", "inner/run.json"]


def test_a_set_of_files_appears_together_with_its_marker_last(tmp_path):
    out = tmp_path / "trajectory.csv"
    with staged_files(out, out.with_suffix(".json")) as tmp:
        write_text(tmp / "trajectory.csv", "old\n")
        write_json(tmp / "trajectory.json", {"trajectory": str(tmp / "trajectory.csv")})
    before = snapshot(tmp_path)
    marker = json.loads((tmp_path / "trajectory.json").read_text())
    assert marker["trajectory"] == str(out) and [f["path"] for f in marker["files"]] == ["trajectory.csv"]
    with pytest.raises(KeyboardInterrupt):
        with staged_files(out, out.with_suffix(".json")) as tmp:
            write_text(tmp / "trajectory.csv", "new\n")
            raise KeyboardInterrupt
    assert snapshot(tmp_path) == before


# --- every command --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    """A small open-sky survey (one exposure every 6 s), a stand-in calibration, a DG run of it."""
    from mmsba.georef.stand_in import write_stand_in_calibration
    from mmsba.sim.scenario import simulate

    base = tmp_path_factory.mktemp("survey")
    _, proj, truth = simulate("survey", 2, base / "sim", indoor_minutes=0.0, exposure_interval_s=6.0)
    cal = write_stand_in_calibration(truth / "calibration.json", base / "calibration.json", seed=1)
    r = runner.invoke(app, ["dg", str(proj), "--calibration", str(cal), "--cameras", str(truth / "cameras.json"),
                            "--out", str(base / "dg")])
    assert r.exit_code == 0, r.output
    return {"base": base, "project": proj, "truth": truth, "calibration": cal, "dg": base / "dg"}


@pytest.fixture(scope="module")
def nav_inputs(tmp_path_factory):
    from mmsba.sim.gnss import nav_mission, simulate_gnss, write_rtklib_pos
    from mmsba.sim.imu import IMU_GRADES, add_imu_errors, simulate_ideal_imu, write_imu_gpst_csv

    base = tmp_path_factory.mktemp("nav")
    m = nav_mission(outage_minutes=0.5, open_seconds=40.0)
    imu, _ = add_imu_errors(simulate_ideal_imu(m.traj, m.frame, 100.0), IMU_GRADES["navigation"], seed=4)
    lever = (0.0, -0.05, -0.5)
    gnss, _ = simulate_gnss(m.traj, m.frame, lever, rate_hz=4.0, outages=m.outages, seed=5)
    write_imu_gpst_csv(base / "imu.csv", imu, 2374, np.diag([-1.0, 1.0, -1.0]))
    write_rtklib_pos(base / "gnss.pos", gnss, 2374)
    (base / "nav.toml").write_text(
        f"lever_arm_antenna_m = {list(lever)}\nbody_from_imu_rpy_deg = [[180.0, 0.0, 180.0]]\n"
        "align_static_s = 50.0\nstatic_gyro_std_dps = 0.05\n")
    return ["--imu", str(base / "imu.csv"), "--gnss", str(base / "gnss.pos"), "--config", str(base / "nav.toml")]


def _interrupt_at_the_end(monkeypatch):
    """Ctrl-C when every output file is written, just before run.json: the worst moment for a mix."""
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    import importlib

    # import them all first: one imported while mmsba.provenance is patched would keep the patch for good
    modules = [importlib.import_module(m) for m in ("mmsba.provenance", "mmsba.ba.job", "mmsba.calibration.run",
                                                    "mmsba.demo")]
    for module in modules:
        monkeypatch.setattr(module, "record_run", interrupted)


def _eop_with_sigmas(sim_truth: Path, out: Path) -> Path:
    from mmsba.io.eop import read_eop, write_eop

    eop = read_eop(sim_truth / "eop.csv")
    rng = np.random.default_rng(3)
    sig = np.array([0.005] * 3 + [np.radians(0.01)] * 3)
    eop.center += rng.normal(0, sig[:3], eop.center.shape)
    eop.opk += rng.normal(0, sig[3:], eop.opk.shape)
    eop.sigma = np.tile(sig, (len(eop), 1))
    write_eop(out, eop)
    return out


def _args(command: str, s: dict, out: Path) -> list[str]:
    p, cal, dg = str(s["project"]), str(s["calibration"]), str(s["dg"])
    return {"simulate": ["simulate", "--scenario", "survey", "--indoor-minutes", "0", "--exposure-interval", "6"],
            "field-ba": ["field-ba", p],
            "boresight": ["boresight", p, "--eop", str(s.get("eop", "eop.csv"))],
            "dg": ["dg", p, "--calibration", cal, "--cameras", str(s["truth"] / "cameras.json")],
            "report": ["report", dg, "--no-render"],
            "demo": ["demo"]}[command] + ["--out", str(out)]


@pytest.mark.parametrize("command", ["simulate", "boresight", "dg", "report"])
def test_interrupted_command_keeps_the_previous_result(survey, tmp_path, monkeypatch, command):
    if command == "boresight":
        survey = {**survey, "eop": _eop_with_sigmas(survey["truth"], tmp_path / "eop.csv")}
    out = tmp_path / "out"
    before = previous_run(out)
    _interrupt_at_the_end(monkeypatch)
    r = runner.invoke(app, _args(command, survey, out))
    assert r.exit_code == 130, r.output
    assert r.output.strip().splitlines()[-1] == f"interrupted (Ctrl-C): {out} left as it was (previous run kept)"
    assert "Traceback" not in r.output
    assert_untouched(out, before)


def test_interrupted_field_ba_keeps_the_previous_result(survey, tmp_path, monkeypatch):
    def ctrl_c(*args, **kwargs):  # during the adjustment
        raise KeyboardInterrupt

    monkeypatch.setattr("mmsba.ba.job.run_field_ba", ctrl_c)
    out = tmp_path / "out"
    before = previous_run(out)
    r = runner.invoke(app, _args("field-ba", survey, out))
    assert r.exit_code == 130 and f"{out} left as it was" in r.output, r.output
    assert_untouched(out, before)


def test_failed_demo_stage_keeps_the_previous_result(tmp_path, monkeypatch):
    import mmsba.demo as demo

    def broken(ctx):  # a later stage fails after the first stage wrote its folder
        assert (ctx.out / "survey-open-sky" / "project" / "project.toml").is_file()
        raise RuntimeError("stage failed on purpose")

    stages = [s for s in demo.SURVEY_STAGES if s[0] == "simulate open-sky survey"]
    monkeypatch.setattr(demo, "CALIBRATION_STAGES", [])
    monkeypatch.setattr(demo, "SURVEY_STAGES", stages)
    monkeypatch.setattr(demo, "FINAL_STAGES", [("broken stage", broken)])
    out = tmp_path / "demo"
    before = previous_run(out)
    r = runner.invoke(app, ["demo", "--out", str(out)])
    assert r.exit_code == 1, r.output
    assert f"error: stage failed on purpose; {out} left as it was (previous run kept)" in r.output
    assert_untouched(out, before)


def failing_branch_stage(ctx):  # module level: the demo's second process imports it by name
    (ctx.out / "calibration").mkdir(parents=True, exist_ok=True)
    (ctx.out / "calibration" / "half-written").write_text("x")
    raise RuntimeError("branch stage failed on purpose")


def test_failed_calibration_branch_stops_the_demo_and_keeps_the_previous_result(tmp_path, monkeypatch):
    """The calibration branch runs in a second process: its failure ends the run with its message
    before the survey branch's next stage, and nothing of the run is left."""
    import mmsba.demo as demo

    ran = []

    def survey_stage(ctx):
        import time

        ran.append(1)
        time.sleep(2)  # the child fails meanwhile

    monkeypatch.setattr(demo, "CALIBRATION_STAGES", [("failing branch stage", failing_branch_stage)])
    monkeypatch.setattr(demo, "SURVEY_STAGES", [(f"survey stage {k}", survey_stage) for k in range(5)])
    monkeypatch.setattr(demo, "FINAL_STAGES", [])
    out = tmp_path / "demo"
    before = previous_run(out)
    r = runner.invoke(app, ["demo", "--out", str(out)])
    assert r.exit_code == 1, r.output
    assert "calibration branch: branch stage failed on purpose" in r.output, r.output
    assert len(ran) < 5  # stopped early
    assert f"{out} left as it was (previous run kept)" in r.output
    assert_untouched(out, before)
    assert leftovers(out) == []


def test_disk_full_names_the_file_and_keeps_the_previous_result(survey, tmp_path, monkeypatch):
    import errno

    import mmsba.georef.run as georef_run

    def full(path, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(georef_run, "write_json", full)  # dg.json, after the tables were written
    out = tmp_path / "out"
    before = previous_run(out)
    r = runner.invoke(app, _args("dg", survey, out))
    assert r.exit_code == 1 and "Traceback" not in r.output
    line = r.output.strip().splitlines()[-1]
    assert line.startswith(f"error: No space left on device: {out / 'dg.json'}")  # the final name, not the staged
    assert line.endswith(f"{out} left as it was (previous run kept)")
    assert_untouched(out, before)


def test_interrupted_nav_keeps_the_previous_files(nav_inputs, tmp_path, monkeypatch):
    out = tmp_path / "trajectory.csv"
    r = runner.invoke(app, ["nav", *nav_inputs, "--out", str(out)])
    assert r.exit_code == 0, r.output
    summary = json.loads(out.with_suffix(".json").read_text())
    assert [f["path"] for f in summary["files"]] == ["trajectory.csv", "trajectory_cov.npz", "trajectory_forward.csv",
                                                     "trajectory_qc.html", "trajectory_qc.md", "trajectory_qc.png"]
    assert summary["trajectory"] == str(out) and summary["complete"] is True
    with staged_files(out, out.with_suffix(".json")) as tmp:  # a previous set that the next run would change
        for name in ("trajectory.csv", "trajectory_forward.csv"):
            write_text(tmp / name, "previous\n")
        write_json(tmp / "trajectory.json", {"previous": True})
    before = snapshot(tmp_path)

    def ctrl_c(*args, **kwargs):  # both trajectories written, the summary not yet
        raise KeyboardInterrupt

    monkeypatch.setattr("mmsba.nav.output.write_json_summary", ctrl_c)
    r = runner.invoke(app, ["nav", *nav_inputs, "--out", str(out)])
    assert r.exit_code == 130 and "left as it was" in r.output, r.output
    assert snapshot(tmp_path) == before


def test_real_ctrl_c_during_the_demo_keeps_the_previous_result(tmp_path):
    """SIGINT to a running `mmsba demo` once its first stage has written files into the staging folder."""
    import signal
    import time

    out = tmp_path / "demo"
    before = previous_run(out)
    p = subprocess.Popen([sys.executable, "-m", "cli.main", "demo", "--out", str(out)], cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"},
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not list(tmp_path.glob(".demo.partial-*/calibration/project/project.toml")):
            assert p.poll() is None and time.monotonic() < deadline, "the demo ended or stalled before its first stage"
            time.sleep(0.2)
        p.send_signal(signal.SIGINT)
        try:
            _, err = p.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            # a SIGINT that lands inside a Ceres solve can be taken by the solver's own interrupt check and
            # not reach Python (seen once in CI): a user presses Ctrl-C again
            p.send_signal(signal.SIGINT)
            _, err = p.communicate(timeout=120)
    finally:
        p.kill()
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == f"interrupted (Ctrl-C): {out} left as it was (previous run kept)"
    assert "Traceback" not in err
    assert_untouched(out, before)


ALL = ["simulate", "field-ba", "boresight", "dg", "report", "demo"]


@pytest.mark.parametrize("command", ALL)
def test_out_with_other_files_is_refused_and_kept(tmp_path, command):
    """Before any work: the inputs do not even exist, the refusal of --out comes first."""
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    s = {"project": tmp_path / "no-project", "calibration": tmp_path / "no.json", "dg": tmp_path / "no-dg",
         "truth": tmp_path / "no-truth"}
    r = runner.invoke(app, _args(command, s, out))
    assert r.exit_code == 2, r.output
    assert any(line.startswith(f"error: {out}: holds files (e.g. notes.txt) but no run.json")
               for line in r.output.splitlines()), r.output
    assert snapshot(out) == {"notes.txt": b"mine"} and leftovers(out) == []


@pytest.mark.parametrize("command", [*ALL, "nav"])
def test_out_under_a_file_is_refused_before_any_work(tmp_path, command, nav_inputs, monkeypatch):
    (tmp_path / "file.txt").write_text("x")
    out = tmp_path / "file.txt" / "sub"
    s = {"project": tmp_path / "no-project", "calibration": tmp_path / "no.json", "dg": tmp_path / "no-dg",
         "truth": tmp_path / "no-truth"}
    if command == "nav":
        def never(*args, **kwargs):
            pytest.fail("navigation ran although --out cannot be written")

        monkeypatch.setattr("mmsba.nav.pipeline.run_navigation", never)
        monkeypatch.setattr("mmsba.nav.pipeline.load_imu", never)
        args = ["nav", *nav_inputs, "--out", str(out / "trajectory.csv")]
    else:
        args = _args(command, s, out)
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    assert any(line.startswith(f"error: {out}") and f"{tmp_path / 'file.txt'} is a file, not a folder" in line
               for line in r.output.splitlines()), r.output


# --- fresh machine: open3d cannot be loaded --------------------------------------------------------

def test_importing_mmsba_never_loads_open3d():
    code = ("import importlib, pkgutil, sys, mmsba, cli.main\n"
            "for m in pkgutil.walk_packages(mmsba.__path__, 'mmsba.'):\n"
            "    importlib.import_module(m.name)\n"
            "print(sorted(k for k in sys.modules if k.split('.')[0] == 'open3d'))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"


LIBUSB = "libusb-1.0.so.0: cannot open shared object file: No such file or directory (blocked by the test)"


@pytest.fixture
def open3d_blocked(tmp_path, monkeypatch):
    """open3d fails to import as on a machine without libusb, here and in child processes."""
    block = tmp_path / "block"
    (block / "open3d").mkdir(parents=True)
    (block / "open3d" / "__init__.py").write_text(f"raise ImportError({LIBUSB!r})\n")
    monkeypatch.syspath_prepend(str(block))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(block), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    for k in [k for k in sys.modules if k.split(".")[0] == "open3d"]:
        monkeypatch.delitem(sys.modules, k)
    with pytest.raises(ImportError, match="libusb"):
        import open3d  # noqa: F401
    return block


def test_dg_and_report_without_open3d(survey, tmp_path, open3d_blocked):
    from plyfile import PlyData

    s = survey
    dg = tmp_path / "dg"
    r = runner.invoke(app, _args("dg", s, dg))
    assert r.exit_code == 0, r.output
    summary = json.loads((dg / "dg.json").read_text())
    pts = PlyData.read(dg / "points.ply")["vertex"]
    assert pts.count == summary["counts"]["intersected"] > 10
    assert PlyData.read(dg / "cameras.ply")["vertex"].count == summary["counts"]["images"]
    assert PlyData.read(dg / "trajectory.ply")["edge"].count > 10
    rep = tmp_path / "report"
    r = runner.invoke(app, ["report", str(dg), "--out", str(rep)])
    assert r.exit_code == 0, r.output
    skipped = [line for line in r.output.splitlines() if line.startswith("3D overview skipped:")]
    assert len(skipped) == 1 and "libusb" in skipped[0] and "`apt-get install libusb-1.0-0`" in skipped[0]
    j = json.loads((rep / "report.json").read_text())
    assert not j["overview_rendered"] and "apt-get install libusb-1.0-0" in j["overview_note"]
    assert "apt-get install libusb-1.0-0" in (rep / "report.html").read_text()
    assert not (rep / "overview.png").exists()


@pytest.mark.slow
def test_demo_without_open3d(tmp_path, open3d_blocked):
    """The README's first command on a machine where open3d cannot load (about 40 s, more on a busy machine)."""
    out = tmp_path / "mmsba-demo"
    r = runner.invoke(app, ["demo", "--out", str(out)])
    assert r.exit_code == 0, r.output
    skipped = [line for line in r.output.splitlines() if line.startswith("3D overview skipped:")]
    assert len(skipped) == 1 and "apt-get install libusb-1.0-0" in skipped[0], r.output
    s = json.loads((out / "summary.json").read_text())
    assert not s["report"]["overview_rendered"] and "libusb-1.0-0" in s["report"]["overview_note"]
    assert "3D overview skipped" in (out / "summary.md").read_text()
    from plyfile import PlyData

    assert PlyData.read(out / "dg-open-sky" / "points.ply")["vertex"].count > 10
    listed = {f["path"] for f in json.loads((out / MANIFEST).read_text())["files"]}
    assert {"summary.json", "report/report.html", "feedback/with/points.csv", "field-ba/eop.csv"} <= listed
    assert leftovers(out) == []
