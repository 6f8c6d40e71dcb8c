"""Bad navigation inputs through ``mmsba nav``: refused with exit 2 naming the file and line, or (where
leaving lines out is safe) skipped, counted in the summary's ``input_checks`` and said on the console.

The inputs are a cart at rest: 40 s of 100 Hz IMU (GPS-time CSV, or the raw CSV with its .tag) and 2 Hz
GNSS fixes, written here (no simulation), so a clean run takes about a second.
"""

import json
import re
import shutil
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mmsba.nav.config import RULES, NavConfig
from mmsba.nav.readers import GPS_EPOCH_UNIX, WEEK, read_imu_csv_tag
from mmsba.sim.imu import ImuData, write_imu_raw_with_tag

runner = CliRunner()
T0, SECONDS, RATE, WEEK_NO = 200000.0, 40.0, 100, 2374
CONFIG = "align_static_s = 20.0\nepoch_rate_hz = 10.0\n"


def pos_line(t: float, lat=22.9968, lon=120.2188, h=30.0) -> str:
    d = datetime.fromtimestamp(GPS_EPOCH_UNIX, UTC) + timedelta(seconds=WEEK_NO * WEEK + t)
    return (f"{d:%Y/%m/%d %H:%M:%S}.{round(t * 1000) % 1000:03d} {lat:.9f} {lon:.9f} {h:.4f} 1 12 "
            "0.0100 0.0100 0.0200 0.0000 0.0000 0.0000 0.0 0.0")


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("nav-inputs")
    rng = np.random.default_rng(1)
    t = T0 + np.arange(int(SECONDS * RATE)) / RATE
    acc = np.tile([0.0, 0.0, -1.0], (len(t), 1)) + rng.normal(0, 1e-4, (len(t), 3))  # FRD at rest, g
    gyr = rng.normal(0, 1e-3, (len(t), 3))  # deg/s
    rows = [f"{WEEK_NO},{ti:.6f}," + ",".join(f"{v:.6f}" for v in (*a, *g))
            for ti, a, g in zip(t, acc, gyr, strict=True)]
    (root / "imu.csv").write_text("# at rest\ngps_week,gps_sow_s,acc_x_g,acc_y_g,acc_z_g,gyro_x_dps,gyro_y_dps,"
                                  "gyro_z_dps\n" + "\n".join(rows) + "\n")
    dt = 1.0 / RATE
    write_imu_raw_with_tag(root / "raw.csv", ImuData(t + 0.5 * dt, np.radians(gyr) * dt, acc * 9.80665 * dt),
                           WEEK_NO)
    g = ["% GPST latitude(deg) longitude(deg) height(m) Q ns sdn(m) sde(m) sdu(m) sdne(m) sdeu(m) sdun(m) age ratio"]
    g += [pos_line(T0 + 0.25 + 0.5 * k) for k in range(int(SECONDS * 2) - 1)]
    (root / "gnss.pos").write_text("\n".join(g) + "\n")
    (root / "nav.toml").write_text(CONFIG)
    return root


def run(w: Path, imu: str = "imu.csv"):
    return runner.invoke(app, ["nav", "--imu", str(w / imu), "--gnss", str(w / "gnss.pos"), "--config",
                               str(w / "nav.toml"), "--out", str(w / "out" / "trajectory.csv")])


def flat(text: str) -> str:
    return re.sub(r"\s+", "", text)


def broken(base: Path, tmp_path: Path, rel: str, mutate, *expect: str, imu: str = "imu.csv",
           named: str | None = None) -> str:
    """Break ``rel``; assert exit 2, the file's name (or ``named``) and each ``expect`` in the message, no
    traceback and no output written."""
    w = tmp_path / "w"
    shutil.copytree(base, w)
    mutate(w / rel)
    r = run(w, imu)
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and isinstance(r.exception, SystemExit), r.output
    for fragment in (named or Path(rel).name, *expect):
        assert flat(fragment) in flat(r.output), (fragment, r.output)
    assert not (w / "out").exists(), "a refused run wrote output"
    return r.output


def skipped(base: Path, tmp_path: Path, rel: str, mutate, imu: str = "imu.csv") -> tuple[str, dict]:
    """Break ``rel`` where skipping is safe: exit 0, a warning on the console, the summary's counts."""
    w = tmp_path / "w"
    shutil.copytree(base, w)
    mutate(w / rel)
    r = run(w, imu)
    assert r.exit_code == 0, r.output
    summary = json.loads((w / "out" / "trajectory.json").read_text())
    assert summary["input_warnings"] and "warning" in r.output
    return r.output, summary["input_checks"]


def edit_line(k: int, fn):
    def f(p):
        ls = p.read_text().split("\n")
        ls[k - 1] = fn(ls[k - 1])
        p.write_text("\n".join(ls))
    return f


def set_field(k: int, i: int, value: str, sep: str = ","):
    def fn(line):
        c = line.split(sep)
        c[i] = value
        return sep.join(c)
    return edit_line(k, fn)


def keep_lines(n: int):
    return lambda p: p.write_text("\n".join(p.read_text().split("\n")[:n]) + "\n")


def swap_lines(a: int, b: int):
    def f(p):
        ls = p.read_text().split("\n")
        ls[a - 1], ls[b - 1] = ls[b - 1], ls[a - 1]
        p.write_text("\n".join(ls))
    return f


def drop_lines(a: int, b: int):
    def f(p):
        ls = p.read_text().split("\n")
        p.write_text("\n".join(ls[: a - 1] + ls[b:]))
    return f


def append(text: str):
    return lambda p: p.write_text(p.read_text() + text)


def test_clean_inputs_run(base, tmp_path):
    for imu in ("imu.csv", "raw.csv"):
        r = run(base, imu)
        assert r.exit_code == 0, r.output
        s = json.loads((base / "out" / "trajectory.json").read_text())
        assert s["input_warnings"] == [] and s["input_checks"]["imu"]["holes"] == 0
        assert s["input_checks"]["gnss"]["inside_imu_span"] == 79
        shutil.rmtree(base / "out")


# ---- NaN/inf, malformed lines: skipped and counted where safe, else refused --------------------------

def test_non_finite_imu_line_is_skipped_and_counted(base, tmp_path):
    out, checks = skipped(base, tmp_path, "imu.csv", set_field(1000, 3, "nan"))
    assert checks["imu"]["skipped"] == {"non-finite values": {"lines": 1, "first_line": 1000}}
    assert flat("imu.csv: skipped 1 line(s) with non-finite values (first: line 1000)") in flat(out)
    assert checks["imu"]["samples"] == SECONDS * RATE - 1


def test_non_finite_gnss_line_is_skipped_and_counted(base, tmp_path):
    out, checks = skipped(base, tmp_path, "gnss.pos", set_field(30, 2, "inf", " "))
    assert checks["gnss"]["skipped"] == {"non-finite values": {"lines": 1, "first_line": 30}}
    assert checks["gnss"]["fixes"] == SECONDS * 2 - 2


def test_many_broken_lines_are_refused(base, tmp_path):
    def mutate(p):
        ls = p.read_text().split("\n")
        for k in range(100, 200):
            ls[k] = ls[k].replace(",", ",nan,", 1)
        p.write_text("\n".join(ls))
    broken(base, tmp_path, "imu.csv", mutate, "line 101", "unreadable")


def test_malformed_imu_line_is_counted_and_does_not_shift_the_raw_timing(base, tmp_path):
    out, checks = skipped(base, tmp_path, "imu.csv", set_field(500, 5, "1.0,2.0"))
    assert checks["imu"]["skipped"] == {"9 fields instead of 8": {"lines": 1, "first_line": 500}}
    shutil.rmtree(tmp_path / "w")
    w = tmp_path / "raw"
    shutil.copytree(base, w)
    clean, _ = read_imu_csv_tag(w / "raw.csv")
    edit_line(700, lambda s: s[:20])(w / "raw.csv")
    back, _ = read_imu_csv_tag(w / "raw.csv")
    assert back.skipped.counts == {"2 fields instead of 7": 1}
    keep = clean.lines != 700
    np.testing.assert_array_equal(back.t, clean.t[keep])  # the other samples keep their times
    shutil.rmtree(w)
    # the first complete line fixes the time origin: refused
    broken(base, tmp_path, "raw.csv", edit_line(2, lambda s: s[:10]), "line 2", "time mapping", imu="raw.csv")


# ---- too short, holes, order, duplicates of the IMU --------------------------------------------------

@pytest.mark.parametrize("mutate, expect", [
    (keep_lines(3), ["1 readable IMU line"]),
    (keep_lines(900), ["covers", "align_static_s"]),
    (drop_lines(1500, 1700), ["line 1500", "after line 1499", "hole of 2.020", "imu_max_gap_s"]),
    (swap_lines(800, 802), ["line 801", "out of order"]),
    (set_field(300, 0, "2380"), ["out of order"]),  # another week on one line: far in the future, then back
    (set_field(300, 0, "w"), ["line 300", "gps_week"]),
    (lambda p: p.write_text(p.read_text().replace(",-1.0", ",-9.80665").replace(",-0.99", ",-9.7")),
     ["not gravity"]),
], ids=["few-lines", "few-seconds", "hole", "out-of-order", "week-jump", "week-text", "not-in-g"])
def test_imu_record_refused(base, tmp_path, mutate, expect):
    broken(base, tmp_path, "imu.csv", mutate, *expect)


def test_imu_duplicates_and_small_holes_are_counted(base, tmp_path):
    def mutate(p):
        ls = p.read_text().split("\n")
        p.write_text("\n".join(ls[:400] + [ls[399]] + ls[400:1000] + ls[1010:]))  # line 401 again; 10 lost
    out, checks = skipped(base, tmp_path, "imu.csv", mutate)
    assert checks["imu"]["skipped"] == {"a time given twice (the first kept)": {"lines": 1, "first_line": 401}}
    assert checks["imu"]["holes"] == 1 and checks["imu"]["missing_samples"] == 10
    assert "hole" in out


# ---- the time tag of the raw CSV ---------------------------------------------------------------------

@pytest.mark.parametrize("mutate, named, expect", [
    (lambda p: p.write_bytes(p.read_bytes()[: 76 + (len(p.read_bytes()) - 76) // 16 * 8]), "raw.csv.tag",
     ["covers another part"]),
    (lambda p: p.write_bytes(p.read_bytes()[:40]), "raw.csv.tag", ["TIMETAG"]),
    (lambda p: p.unlink(), "raw.csv", ["unknown IMU format"]),
], ids=["half", "truncated", "missing"])
def test_time_tag_refused(base, tmp_path, mutate, named, expect):
    broken(base, tmp_path, "raw.csv.tag", mutate, *expect, imu="raw.csv", named=named)


# ---- GNSS against the IMU ----------------------------------------------------------------------------

def shift_dates(days: int):
    def f(p):
        def fn(m):
            d = datetime.strptime(m[0], "%Y/%m/%d") + timedelta(days=days)
            return d.strftime("%Y/%m/%d")
        p.write_text(re.sub(r"^\d{4}/\d{2}/\d{2}", fn, p.read_text(), flags=re.MULTILINE))
    return f


@pytest.mark.parametrize("mutate, expect", [
    (shift_dates(1), ["do not overlap", "another day"]),
    (shift_dates(7), ["do not overlap", "2025-07-15"]),
    (swap_lines(20, 22), ["line 21", "out of order"]),
    (edit_line(20, lambda s: s + "\n" + s), ["line 21", "given twice"]),
    (set_field(20, 2, "99.0", " "), ["line 20", "out of range"]),
    (set_field(20, 5, "x", " "), ["line 20", "cannot parse"]),
    (set_field(20, 8, "-0.01", " "), ["line 20", "negative sigma"]),
    (edit_line(20, lambda s: s[:40]), ["line 20", "columns"]),
    (lambda p: p.write_text(p.read_text().replace(" 1 12 ", " 5 12 ")), ["gnss_accept_q"]),
    (lambda p: p.write_text("\n".join(x for x in p.read_text().split("\n")[:-1] if not x.startswith("2025/07/08 07:33")
                                      or x.startswith("2025/07/08 07:33:5"))), ["first accepted fix"]),
], ids=["other-day", "other-week", "out-of-order", "twice", "latitude", "text", "negative-sigma", "short-line",
        "no-accepted", "late-first-fix"])
def test_gnss_refused(base, tmp_path, mutate, expect):
    broken(base, tmp_path, "gnss.pos", mutate, *expect)


# ---- the config: types, ranges, unknown keys, TOML syntax --------------------------------------------

@pytest.mark.parametrize("text, expect", [
    ("epoch_rate_hz = 0\n", ["line 1", "epoch_rate_hz", "must be positive"]),
    ('epoch_rate_hz = "ten"\n', ["line 1", "epoch_rate_hz", "must be a number"]),
    ("epoch_rate_hz = 1000.0\n", ["epoch_rate_hz", "above the IMU rate"]),
    ("zupt_sigma_mps = -1.0\n", ["line 1", "zupt_sigma_mps", "positive"]),
    ("epoch_rate = 5\n", ["line 1", "unknown config key"]),
    ('zupt = "yes"\n', ["line 1", "zupt", "true or false"]),
    ("lever_arm_antenna_m = [0.0, 1.0]\n", ["line 1", "lever_arm_antenna_m", "3 numbers"]),
    ("gnss_outages = [[10.0, 5.0]]\n", ["line 1", "gnss_outages", "after t0"]),
    ('alignment = "magic"\n', ["line 1", "alignment", "static"]),
    ('imu_grade = "superb"\n', ["line 1", "imu_grade", "one of"]),
    ("[imu]\narw_deg_rth = -0.1\n", ["line 4", "arw_deg_rth", "negative"]),
    ("[imu]\nfoo = 1\n", ["line 4", "unknown [imu] key"]),
    ("x = = 1\n", ["line 1", "not valid TOML"]),
], ids=["zero", "string", "above-imu-rate", "negative-sigma", "unknown", "bool", "shape", "window", "choice",
        "grade", "imu-negative", "imu-unknown", "syntax"])
def test_config_refused(base, tmp_path, text, expect):
    def mutate(p):
        rest = "align_static_s = 20.0\n" + ("" if "epoch_rate_hz" in text else "epoch_rate_hz = 10.0\n")
        p.write_text(rest + text if text.startswith("[") else text + rest)  # a table goes last
    broken(base, tmp_path, "nav.toml", mutate, *expect)


def test_every_config_field_has_a_rule():
    from dataclasses import fields

    assert {f.name for f in fields(NavConfig)} == set(RULES)
    for f in fields(NavConfig):  # the defaults obey their own rules
        assert RULES[f.name](getattr(NavConfig(), f.name)) is None, f.name


# ---- bytes that are not UTF-8 ------------------------------------------------------------------------

@pytest.mark.parametrize("rel, line, imu", [("imu.csv", 50, "imu.csv"), ("gnss.pos", 7, "imu.csv"),
                                            ("nav.toml", 1, "imu.csv"), ("raw.csv", 60, "raw.csv")])
def test_non_utf8_bytes_name_file_and_line(base, tmp_path, rel, line, imu):
    def mutate(p):
        b = p.read_bytes().split(b"\n")
        b[line - 1] = b[line - 1][:2] + b"\xff\xfe" + b[line - 1][2:]
        p.write_bytes(b"\n".join(b))
    broken(base, tmp_path, rel, mutate, f"line {line}", "not UTF-8", imu=imu)
