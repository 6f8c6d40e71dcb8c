"""Benchmark: mutation score of mmsba/geometry, mmsba/georef and mmsba/calibration (issue 10), with mutmut.

Run (from the repository root): PYTHONPATH=. python benchmarks/mutation.py [--sample N] [--seed S]
    [--all PACKAGE ...] [--results mutation.json] [--survivors survivors.txt]

mutmut ([tool.mutmut] in pyproject.toml: what is mutated and which test files run) copies the tree into
`mutants/`, makes every mutant (an operator, constant, argument or string changed in one place), runs the
tests that reach the mutated function (one fork per mutant) and records killed / survived / no tests.
Mutants of the packages named by --all are all run; of the others a random sample of --sample (seeded),
so the score is an estimate with a Clopper-Pearson 95 % interval. "No tests" (no selected test reaches the
function) counts as survived. The simulations the tests make are cached across mutants
(MMSBA_TEST_SIM_CACHE, tests/conftest.py): the simulator is not under mutation.
Prints one row per module and per package, and the surviving mutants (`mutmut show NAME` shows one).
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from scipy.stats import beta

PACKAGES = ("geometry", "georef", "calibration")
DETECTED = {"killed", "timeout", "segfault", "caught by type check"}
STATUS = {1: "killed", 3: "killed", 0: "survived", 5: "no tests", 33: "no tests", 34: "skipped", 36: "timeout",
          37: "caught by type check", -24: "timeout", 24: "timeout", 152: "timeout", 255: "timeout",
          -11: "segfault", -9: "segfault", None: "not checked"}


def mutmut(args: list[str], env: dict, allow_no_match: bool = False) -> None:
    """Run mutmut, keeping its spinner out of the log but its failures in."""
    t0 = time.time()
    p = subprocess.run([sys.executable, "-m", "mutmut", *args], env=env, capture_output=True, text=True)
    tail = "\n".join(line for line in p.stdout.replace("\r", "\n").splitlines() if "⠋" not in line)[-1500:]
    print(f"  mutmut {args[0]} ({len(args) - 1} names): {time.time() - t0:.0f} s", flush=True)
    if p.returncode != 0 and not (allow_no_match and "nothing matches" in p.stderr):
        raise SystemExit(f"mutmut failed ({p.returncode}):\n{tail}\n{p.stderr[-3000:]}")


def results(root: Path) -> dict[str, str]:
    """Mutant name -> status, from mutmut's .meta files."""
    out = {}
    for meta in (root / "mutants" / "mmsba").rglob("*.py.meta"):
        for name, code in json.loads(meta.read_text()).get("exit_code_by_key", {}).items():
            out[name] = STATUS.get(code, "suspicious")
    return out


_DTYPE = re.compile(r",\s*(dtype=)?(float|None)(?=\))|\.astype\((float|None)\)")


def dtype_only(root: Path, names: list[str]) -> set[str]:
    """The mutants whose only change is a ``dtype=float`` / ``float`` argument of ``np.asarray`` or ``astype``
    turned into None or dropped: equivalent wherever the input is numeric (numpy promotes it to float in the
    next operation), so they survive every test; counted apart, not as killed."""
    out, trees = set(), {}
    for n in names:
        mod, func = n.rsplit(".", 1)
        path = root / "mutants" / Path(*mod.split(".")).with_suffix(".py")
        if path not in trees:
            trees[path] = {f.name: f for f in ast.walk(ast.parse(path.read_text())) if isinstance(f, ast.FunctionDef)}
        funcs = trees[path]
        orig = funcs.get(func.rsplit("__mutmut_", 1)[0] + "__mutmut_orig")
        mut = funcs.get(func)
        if orig is None or mut is None:
            continue
        a, b = ast.unparse(orig).split("\n", 1)[1], ast.unparse(mut).split("\n", 1)[1]
        if a != b and _DTYPE.sub("", a) == _DTYPE.sub("", b):
            out.add(n)
    return out


def module_of(name: str) -> str:
    return ".".join(name.split(".")[:3])


def interval(k: int, n: int) -> tuple[float, float]:
    lo = beta.ppf(0.025, k, n - k + 1) if k > 0 else 0.0
    hi = beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
    return float(lo), float(hi)


def table(status: dict[str, str], names: list[str], total: Counter, equivalent: set[str]) -> tuple[str, dict]:
    rows, summary = [], {}
    groups: dict[str, list[str]] = defaultdict(list)
    for n in names:
        groups[module_of(n)].append(n)
        groups[".".join(n.split(".")[:2])].append(n)
    lines = ["| module | mutants | run | killed | survived | no tests | score | 95 % | dtype-only | score without |",
             "|---|---:|---:|---:|---:|---:|---:|---|---:|---:|"]
    for g in sorted(groups, key=lambda s: (s.split(".")[1], s.count("."), s)):
        c = Counter(status[n] for n in groups[g])
        run = sum(c.values())
        k = sum(c[s] for s in DETECTED)
        lo, hi = interval(k, run)
        bold = "**" if g.count(".") == 1 else ""
        eq = sum(1 for n in groups[g] if n in equivalent)
        lines.append(f"| {bold}{g}{bold} | {total[g]} | {run} | {k} | {c['survived'] + c['suspicious']} | "
                     f"{c['no tests']} | {bold}{100 * k / run:.1f} %{bold} | [{100 * lo:.1f}, {100 * hi:.1f}] | "
                     f"{eq} | {100 * k / max(run - eq, 1):.1f} % |")
        summary[g] = {"mutants": total[g], "run": run, "detected": k, "counts": dict(c), "score": k / run,
                      "ci95": [lo, hi], "dtype_only_survivors": eq, "score_without_dtype_only": k / max(run - eq, 1)}
    # the three packages together: the stratified estimate (each package's score weighted by its mutant
    # count; the sampling variance of the sampled ones, with the finite-population correction)
    pk = [g for g in summary if g.count(".") == 1]
    N = sum(summary[g]["mutants"] for g in pk)
    est = sum(summary[g]["mutants"] * summary[g]["score"] for g in pk) / N
    est_eq = sum(summary[g]["mutants"] * summary[g]["score_without_dtype_only"] for g in pk) / N
    var = sum((summary[g]["mutants"] / N) ** 2 * summary[g]["score"] * (1 - summary[g]["score"])
              / summary[g]["run"] * (1 - summary[g]["run"] / summary[g]["mutants"]) for g in pk)
    half = 1.96 * np.sqrt(var)
    lines.append(f"| **all three (stratified)** | {N} | {sum(summary[g]['run'] for g in pk)} | | | | "
                 f"**{100 * est:.1f} %** | [{100 * (est - half):.1f}, {100 * (est + half):.1f}] | | "
                 f"{100 * est_eq:.1f} % |")
    summary["all"] = {"mutants": N, "score": est, "ci95": [est - half, est + half], "score_without_dtype_only": est_eq}
    rows.append("\n".join(lines))
    return "\n".join(rows), summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sample", type=int, default=600, help="mutants sampled from the packages not in --all")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--all", nargs="*", default=["geometry"], choices=PACKAGES, help="packages run in full")
    ap.add_argument("--max-children", type=int, default=2)
    ap.add_argument("--results", type=Path, help="write the table's figures and every status as JSON")
    ap.add_argument("--survivors", type=Path, help="write the surviving mutants' names, one per line")
    ap.add_argument("--sim-cache", type=Path, help="simulation cache folder (default: a temporary one)")
    ap.add_argument("--from-results", type=Path, help="print the table of an earlier --results file, run nothing")
    a = ap.parse_args()
    if a.from_results:
        saved = json.loads(a.from_results.read_text())
        status = saved["status"]
        total = Counter({g: v["mutants"] for g, v in saved["summary"].items() if g != "all"})
        eq = {n for n, v in saved.get("dtype_only", {}).items() if v} or set(saved.get("dtype_only_names", []))
        print(table(status, list(status), total, eq)[0])
        return
    root = Path.cwd()
    if not (root / "pyproject.toml").is_file() or "[tool.mutmut]" not in (root / "pyproject.toml").read_text():
        raise SystemExit("run from the repository root (pyproject.toml with [tool.mutmut])")
    cache = a.sim_cache or Path(tempfile.mkdtemp(prefix="mmsba-sim-cache-"))
    env = dict(os.environ, MMSBA_TEST_SIM_CACHE=str(cache), PYTHONPATH="")
    t0 = time.time()
    # 1. make the mutants and the test statistics (which tests reach which function); no mutant matches
    mutmut(["run", "--max-children", str(a.max_children), "mmsba.no_such_module.*"], env, allow_no_match=True)
    everything = results(root)
    total = Counter()
    for n in everything:
        total[module_of(n)] += 1
        total[".".join(n.split(".")[:2])] += 1
    full = sorted(n for n in everything if n.split(".")[1] in a.all)
    rest = sorted(n for n in everything if n.split(".")[1] not in a.all)
    rng = np.random.default_rng(a.seed)
    sample = sorted(rng.choice(rest, size=min(a.sample, len(rest)), replace=False).tolist()) if rest else []
    picked = full + sample
    print(f"{len(everything)} mutants; running {len(full)} ({', '.join(a.all) or 'none'} in full) + "
          f"{len(sample)} sampled (seed {a.seed})", flush=True)
    # 2. run them, in chunks so that progress shows
    chunk = 1000  # each call re-runs the clean tests first
    for i in range(0, len(picked), chunk):
        mutmut(["run", "--max-children", str(a.max_children), *picked[i:i + chunk]], env)
        print(f"  {min(i + chunk, len(picked))}/{len(picked)} mutants run", flush=True)
    status = results(root)
    equivalent = dtype_only(root, [n for n in picked if status[n] not in DETECTED])
    text, summary = table(status, picked, total, equivalent)
    print(f"\nmutation score (mutmut, {time.time() - t0:.0f} s; killed = killed, timeout or crash; "
          f"'no tests' counts as survived)\n")
    print(text)
    surv = [n for n in picked if status[n] not in DETECTED]
    print(f"\n{len(surv)} not killed ({len(equivalent)} of them dtype-only, see dtype_only()); mutmut show NAME "
          "shows one; by function:")
    for f, k in Counter(n.rsplit("__mutmut_", 1)[0] for n in surv).most_common(25):
        print(f"  {k:4d}  {f}")
    if a.survivors:
        tag = {n: "\tdtype-only" if n in equivalent else "" for n in surv}
        a.survivors.write_text("".join(f"{n}\t{status[n]}{tag[n]}\n" for n in surv))
    if a.results:
        a.results.write_text(json.dumps({"seed": a.seed, "sample": a.sample, "all": a.all, "summary": summary,
                                         "status": {n: status[n] for n in picked},
                                         "dtype_only_names": sorted(equivalent)}, indent=1))


if __name__ == "__main__":
    main()
