"""A DG run folder must agree with itself before anything is reported from it.

``mmsba dg`` writes dg.json (counts, Table 3) beside checkpoints.csv and points.csv (the rows they were
computed from). A folder where they disagree (a table emptied or edited, files from two runs) is
refused, naming both files, rather than reported with figures nobody can trace. Table 3 is recomputed
from checkpoints.csv (its unflagged rows) and compared with dg.json's at the precision the CSV keeps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmsba.io.errors import InputError
from mmsba.report.accuracy import COLUMNS, ROWS, table3_of

SUMMARY_KEYS = ("counts", "table3", "nees", "object_distance_m", "frame", "options")
COUNT_KEYS = ("points", "check_points", "check_points_flagged")


def verify_run(run_dir: str | Path, summary: dict, check_ids: list[str], d: np.ndarray, flag: list[str],
               point_ids: list[str]) -> dict:
    """Raise :class:`InputError` unless dg.json ``summary`` agrees with checkpoints.csv (ids, errors ``d``
    (n, 3) m, flags) and points.csv (``point_ids``); returns Table 3 recomputed from checkpoints.csv."""
    run_dir = Path(run_dir)
    dg, ck, pts = run_dir / "dg.json", run_dir / "checkpoints.csv", run_dir / "points.csv"
    for k in SUMMARY_KEYS:
        if k not in summary:
            raise InputError(dg, f"missing '{k}' (not written by `mmsba dg`, or by an older version)", column=k)
    counts = summary["counts"]
    for k in COUNT_KEYS:
        if not isinstance(counts.get(k), int):
            raise InputError(dg, f"counts.{k} is missing or not a whole number", column=f"counts.{k}")
    disagree = f"{ck.name} and {dg.name} are not from the same run (edited, or files of two runs mixed)"
    if len(check_ids) != counts["check_points"]:
        raise InputError(ck, f"{len(check_ids)} check point(s), but {dg} counts {counts['check_points']}: "
                         + disagree)
    n_flag = sum(bool(f) for f in flag)
    if n_flag != counts["check_points_flagged"]:
        raise InputError(ck, f"{n_flag} flagged check point(s), but {dg} counts {counts['check_points_flagged']}: "
                         + disagree, column="flag")
    if len(point_ids) != counts["points"]:
        raise InputError(pts, f"{len(point_ids)} point(s), but {dg} counts {counts['points']}: "
                         f"{pts.name} and {dg.name} are not from the same run")
    missing = sorted(set(check_ids) - set(point_ids))
    if missing:
        raise InputError(ck, f"check point '{missing[0]}' is not in {pts} ({len(missing)} missing): "
                         f"{ck.name} and {pts.name} are not from the same run", column="point_id")
    ok = np.array([not f for f in flag], bool)
    t3 = table3_of(np.asarray(d, float).reshape(-1, 3)[ok])
    stored = summary["table3"]
    if stored.get("number") != t3["number"]:
        raise InputError(dg, f"Table 3 counts {stored.get('number')} check points, {ck} has {t3['number']} "
                         "unflagged: " + disagree, column="table3.number")
    for r in ROWS:
        for c in COLUMNS:
            a, b = stored.get("rows", {}).get(r, {}).get(c), t3["rows"][r][c]
            if isinstance(a, float) and np.isnan(a):  # older run folders wrote NaN for an absent value
                a = None
            if (a is None) != (b is None) or (b is not None and not np.isclose(a, b, rtol=1e-6, atol=1e-9)):
                raise InputError(dg, f"Table 3 {r} {c} is {a}, but {ck} gives {b}: " + disagree,
                                 column=f"table3.rows.{r}.{c}")
    return t3
