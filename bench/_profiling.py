"""Pieces the expert benchmarks share: bench/experts.py loaded by path, cProfile rows and the rows of
named functions, and a profile result's JSON write and exit.

Imported by the scripts in bench/ while bench/ is still on sys.path (before they drop it, so that
`experts` names the package, not bench/experts.py).
"""

from __future__ import annotations

import importlib.util
import json
import os
import pstats
import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent


def bench_experts():
    """bench/experts.py as a module (its name shadows the experts package, so loaded by path)."""
    spec = importlib.util.spec_from_file_location("bench_experts", _HERE / "experts.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def stat_rows(stats: pstats.Stats) -> list[dict]:
    """One row per profiled function: {"function" (file:line(name)), "name", "calls", "own_s", "cum_s"}."""
    return [{"function": f"{Path(file).name}:{line}({fn})", "name": fn, "calls": nc, "own_s": tt, "cum_s": ct}
            for (file, line, fn), (_, nc, tt, ct, _) in stats.stats.items()]


def watched(rows: list[dict], names, total: float) -> dict:
    """Per function name in `names` (that was profiled), its row with the largest cumulative time:
    calls, cum_pct and own_pct of `total` [s], function."""
    out = {}
    for name in names:
        hits = [r for r in rows if r["name"] == name]
        if hits:
            best = max(hits, key=lambda r: r["cum_s"])
            out[name] = {"calls": best["calls"], "cum_pct": 100 * best["cum_s"] / total,
                         "own_pct": 100 * best["own_s"] / total, "function": best["function"]}
    return out


def write_and_exit(result: dict, out: str) -> None:
    """Record the load average after the run in `result`, write it as JSON to `out`, print the load
    and leave through os._exit (ompl 1.7.0 crashes in interpreter teardown)."""
    result["load_after"] = os.getloadavg()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps(result, indent=1))
    print(f"\nload {result['load_before']} -> {result['load_after']}")
    sys.stdout.flush()
    os._exit(0)
