"""Where the test suite's time goes: JAX's compilation against the tests' own work.

    python benchmarks/suite_time.py [--workers 2] [--top 12]

Runs the README's test command (``python -m pytest -q -n 2 --dist worksteal tests``) with a
plugin (``benchmarks/_suite_plugin.py``) that times every test and listens to JAX's compile
events: tracing to a jaxpr, lowering to StableHLO and XLA's compilation, each with the name
of the function compiled. Prints, and writes to its section of RESULTS.md: the suite's wall
time, the tests' time summed over the workers and the part of it spent compiling, the
functions whose compilations cost most (how many compilations, and their seconds), the test
files by time, and the tests that spend most time outside compilation. A function compiled
many times is compiled once per new argument shape or static configuration (a size bucket, a
Jacobian model, a solver's options).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import fmt, machine, table, write_section

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("trace", "lower", "compile")


def _run(workers: int, folder: str) -> tuple[float, str]:
    env = dict(os.environ, GTTJAX_SUITE_STATS=folder,
               PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT / "benchmarks"), os.environ.get("PYTHONPATH")])))
    cmd = [sys.executable, "-m", "pytest", "-q", "-n", str(workers), "--dist", "worksteal", "tests",
           "-p", "_suite_plugin", "-p", "no:cacheprovider"]
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    last = res.stdout.strip().splitlines()[-1] if res.stdout.strip() else ""
    if res.returncode != 0:
        raise SystemExit(f"the test suite failed ({res.returncode}):\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}")
    m = re.search(r"in ([0-9.]+)s", last)
    return (float(m.group(1)) if m else float("nan")), last


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--top", type=int, default=12)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        wall, last = _run(args.workers, folder)
        tests, functions = {}, collections.defaultdict(lambda: dict.fromkeys(("count",) + KINDS, 0))
        for path in Path(folder).glob("*.json"):
            data = json.loads(path.read_text())
            tests.update(data["tests"])
            for name, entry in data["functions"].items():
                for key, value in entry.items():
                    functions[name][key] += value
    total = sum(t["wall"] for t in tests.values())
    spent = {k: sum(t[k] for t in tests.values()) for k in KINDS}
    compiling = sum(spent.values())
    n_compiles = sum(f["count"] for f in functions.values())
    summary = table(["pytest wall (s)", "tests", "tests' time, all workers (s)", "compiling (s)", "of it: tracing",
                     "lowering", "XLA", "compilations", "outside compilation (s)"],
                    [[fmt(wall), len(tests), fmt(total), f"{fmt(compiling)} ({100 * compiling / total:.0f}%)",
                      fmt(spent["trace"]), fmt(spent["lower"]), fmt(spent["compile"]), n_compiles,
                      fmt(total - compiling)]])
    by_function = sorted(functions.items(), key=lambda kv: -sum(kv[1][k] for k in KINDS))[: args.top]
    functions_table = table(["function", "compilations", "seconds (trace + lower + XLA)", "per compilation (s)"],
                            [[f"`{name}`", f["count"], fmt(sum(f[k] for k in KINDS)),
                              fmt(sum(f[k] for k in KINDS) / f["count"]) if f["count"] else "- (traced only)"]
                             for name, f in by_function])
    files = collections.defaultdict(lambda: [0, 0.0, 0.0])
    for nodeid, t in tests.items():
        entry = files[nodeid.split("::")[0]]
        entry[0] += 1
        entry[1] += t["wall"]
        entry[2] += sum(t[k] for k in KINDS)
    files_table = table(["file", "tests", "time (s)", "compiling (s)"],
                        [[f"`{name}`", n, fmt(w), fmt(c)] for name, (n, w, c) in
                         sorted(files.items(), key=lambda kv: -kv[1][1])])
    running = sorted(tests.items(), key=lambda kv: -(kv[1]["wall"] - sum(kv[1][k] for k in KINDS)))[: args.top]
    tests_table = table(["test", "time (s)", "compiling (s)", "outside compilation (s)"],
                        [[f"`{nodeid.removeprefix('tests/')}`", fmt(t["wall"]), fmt(sum(t[k] for k in KINDS)),
                          fmt(t["wall"] - sum(t[k] for k in KINDS))] for nodeid, t in running])
    text = (f"## Where the test suite's time goes (`python benchmarks/suite_time.py`)\n\n{machine()}; "
            f"`python -m pytest -q -n {args.workers} --dist worksteal tests` ({last}), each test timed and JAX's "
            "compile events counted by a plugin (`benchmarks/_suite_plugin.py`; a test's time includes its "
            "fixtures' first use). Compilations are each process's own: an xdist worker compiles what it runs, "
            "and a program another process wrote to the session's compilation cache costs its tracing and "
            "lowering only.\n\n" + summary + "\n\nThe functions whose compilations cost most:\n\n" + functions_table
            + "\n\nBy test file:\n\n" + files_table + "\n\nThe tests with the most time outside compilation:\n\n"
            + tests_table + "\n")
    print(text)
    write_section("suite_time", text)


if __name__ == "__main__":
    main()
