"""Two runs side by side: the paper's Table 6 ("the rate of progress") from two Table 3s.

Table 6 of Chu & Chiang gives, per column E, N, H, 2D, 3D, ``(RMS_before - RMS_after) / RMS_after``
in units of 100 % (e.g. 4.307 m without and 0.278 m with control-point feedback give 14.49); this is
the plain RMS ratio minus one. We report both: ``rate_of_progress`` (the paper's number) and
``rms_ratio`` = RMS_before / RMS_after.
"""

from __future__ import annotations

from mmsba.report.accuracy import COLUMNS


def table6(before: dict, after: dict) -> dict:
    """Table 6 from two Table 3 dicts (:func:`mmsba.report.accuracy.table3`): ``before`` is the
    reference run (e.g. without control-point feedback), ``after`` the improved one."""
    ratio, rate = {}, {}
    for c in COLUMNS:
        a, b = before["rows"]["RMS"][c], after["rows"]["RMS"][c]
        ratio[c] = a / b if a is not None and b is not None and b > 0 else None  # None: a run without check points
        rate[c] = None if ratio[c] is None else ratio[c] - 1.0
    return {"rms_ratio": ratio, "rate_of_progress": rate, "number_before": before["number"],
            "number_after": after["number"]}


def ratio_text(v: float | None) -> str:
    """A Table 6 cell: two decimals, or a dash when a run had no check points."""
    return "—" if v is None else f"{v:.2f}"


def table6_markdown(t: dict, label_before: str, label_after: str) -> str:
    """Table 6 as Markdown: the paper's row (rate of progress, 100 %) and the plain RMS ratio."""
    head = "| (100%) | " + " | ".join(COLUMNS) + " |\n|---|" + "---:|" * len(COLUMNS) + "\n"
    rate = "| RMS | " + " | ".join(ratio_text(t['rate_of_progress'][c]) for c in COLUMNS) + " |\n"
    ratio = "| RMS ratio | " + " | ".join(ratio_text(t['rms_ratio'][c]) for c in COLUMNS) + " |\n"
    return (f"**The rate of progress** — {label_before} (n = {t['number_before']}) vs {label_after} "
            f"(n = {t['number_after']}); RMS row = (RMS before − RMS after) / RMS after, as in the paper's "
            f"Table 6; RMS ratio = RMS before / RMS after\n\n" + head + rate + ratio)
