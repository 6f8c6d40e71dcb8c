"""Test-session setup.

``MMSBA_TEST_SIM_CACHE=DIR`` keeps every simulation the tests make (``run_simulation``, keyed by its
options) in DIR as a pickle and reuses it. The mutation run (docs/testing.md) sets it: the simulator is
not under mutation, and without the cache every mutant would re-simulate its tests' fields. It is off
by default (CI and developers simulate afresh, so no stale cache can hide a simulator change).
"""

from __future__ import annotations

import hashlib
import os
import pickle
from pathlib import Path

_CACHE = os.environ.get("MMSBA_TEST_SIM_CACHE")

if _CACHE:
    import mmsba.sim.scenario as _scenario

    _simulate = _scenario.run_simulation

    def _cached_run_simulation(opts):
        key = hashlib.sha256(repr(opts).encode()).hexdigest()[:24]
        path = Path(_CACHE) / f"sim-{key}.pkl"
        if path.is_file():
            with path.open("rb") as f:
                return pickle.load(f)
        sim = _simulate(opts)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        with tmp.open("wb") as f:
            pickle.dump(sim, f, protocol=pickle.HIGHEST_PROTOCOL)
        tmp.replace(path)
        return sim

    _scenario.run_simulation = _cached_run_simulation
