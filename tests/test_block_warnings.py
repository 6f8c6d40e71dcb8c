"""summary.json / summary.md warnings of a block adjustment that should not be trusted as it is."""

import numpy as np

from mmsba.block.adjust import BlockResult
from mmsba.block.run import block_warnings


def _result(measurements: int, flagged: int, exhausted: bool = False) -> BlockResult:
    counts = {"measurements": measurements, "measurements_flagged": flagged}
    if exhausted:
        counts["snooping_rounds_exhausted"] = True
    return BlockResult(np.zeros(1), [], [], np.zeros((0, 3)), np.zeros((0, 3, 3)), [], 1.0, 10, 30, [], counts)


def test_warnings():
    assert block_warnings(_result(10_000, 300)) == []  # 3 %: blunders and false alarms
    w = block_warnings(_result(10_000, 900))
    assert len(w) == 1 and "9 % of the measurements" in w[0] and "wrong solution" in w[0]
    w = block_warnings(_result(10_000, 900, exhausted=True))
    assert len(w) == 2 and "--max-rounds (30)" in w[0]
