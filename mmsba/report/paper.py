"""The figures of Chu & Chiang's Tables 3–6, for reports that set ours beside theirs (metres).

Table 3: DG accuracy of the cart in open sky (31 check points, ~7 m object distance); Table 4: points
of interest in the 10-minute indoor GNSS outage without control-point feedback (18 points, ~8 m);
Table 5: the same with feedback (24 points); Table 6: the rate of progress,
``(RMS_before - RMS_after) / RMS_after`` in units of 100 %.
"""

from __future__ import annotations

from mmsba.report.accuracy import COLUMNS


def _table(number: int, avg, std, rms) -> dict:
    return {"number": number, "unit": "m",
            "rows": {"AVG": dict(zip(COLUMNS, avg, strict=True)), "STD": dict(zip(COLUMNS, std, strict=True)),
                     "RMS": dict(zip(COLUMNS, rms, strict=True))}}


TABLE3 = _table(31, (0.011, -0.035, -0.041, 0.036, 0.055), (0.078, 0.06, 0.036, 0.099, 0.105),
                (0.078, 0.068, 0.054, 0.104, 0.117))
TABLE4 = _table(18, (2.7, 1.387, -0.638, 3.035, 3.102), (3.453, 0.96, 1.066, 3.584, 3.739),
                (4.307, 1.671, 1.217, 4.62, 4.777))
TABLE5 = _table(24, (0.016, -0.076, 0.001, 0.078, 0.078), (0.283, 0.266, 0.137, 0.388, 0.412),
                (0.278, 0.271, 0.134, 0.388, 0.41))
TABLE6_RATE = dict(zip(COLUMNS, (14.49, 5.17, 8.08, 10.91, 10.65), strict=True))
