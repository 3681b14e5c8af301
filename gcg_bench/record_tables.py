"""The GCG-Nav 50k tables of record (docs/protocol.md): one table per env, every algorithm's
IQM [95% CI] over its seeds with steps, wall-clock per run and CPU kind, the best baseline in
bold, P(GCG > best baseline) with its CI and a one-line verdict.

"GCG" is the env's GCG of record (gcg; gcg-uncertain on the forest); the baselines are the
algorithms that are neither a GCG nor a reference line (random, scripted). A verdict is decided
only where the two IQM CIs do not overlap.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gcg_bench.registry import ALGOS, gcg_of_record
from gcg_bench.stats import (
    bootstrap_ci,
    iqm,
    probability_of_improvement,
    probability_of_improvement_ci,
)

__all__ = ["record_tables"]

_REFERENCE_LINES = ("random", "scripted")


def _is_baseline(algo: str) -> bool:
    spec = ALGOS.get(algo)
    is_gcg = spec is not None and spec.cls == "gcg_agent:GCG"
    return not is_gcg and algo not in _REFERENCE_LINES


def _cpu(runs: list[dict[str, Any]]) -> str:
    kinds = sorted({str(r.get("machine", "n/a")).split(",")[0] for r in runs})
    return " / ".join(kinds)


def _seeds(runs: list[dict[str, Any]]) -> str:
    seeds = sorted(int(r["seed"]) for r in runs)
    if seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds))


def record_tables(groups: dict[tuple[str, str], Any]) -> list[str]:
    """Markdown lines: the GCG-Nav 50k table of each env in ``groups`` ((env, algo) ->
    :class:`gcg_bench.report.Group`)."""
    lines = ["## GCG-Nav 50k tables", ""]
    for env in sorted({e for e, _ in groups}):
        present = {a: g for (e, a), g in groups.items() if e == env and g.final.size >= 2}
        if not present:
            continue
        stats = {a: (iqm(g.final), bootstrap_ci([g.final])) for a, g in present.items()}
        order = sorted(present, key=lambda a: -stats[a][0])
        baselines = [a for a in order if _is_baseline(a)]
        best = baselines[0] if baselines else None
        lines += [
            f"### GCG-Nav 50k: {env}",
            "",
            "| algo | IQM [m] [95% CI] | seeds | steps | wall-clock / run [min] (CPU) "
            "| training collisions / 1000 steps |",
            "|---|---|---|---:|---|---:|",
        ]
        for algo in order:
            group, (score, (low, high)) = present[algo], stats[algo]
            runs = group.runs
            minutes = np.mean([r["wall_clock_s"] for r in runs]) / 60
            collisions = np.mean([1000 * r["train_collisions"] / r["steps"] for r in runs])
            name = f"**{algo}**" if algo == best else algo
            cell = f"{score:.1f} [{low:.1f}, {high:.1f}]"
            cell = f"**{cell}**" if algo == best else cell
            lines.append(
                f"| {name} | {cell} | {_seeds(runs)} | {int(group.steps[-1])} | "
                f"{minutes:.1f} ({_cpu(runs)}) | {collisions:.1f} |"
            )
        lines += ["", _verdict(env, present, stats, best), ""]
    return lines


def _verdict(env: str, present: dict[str, Any], stats: dict[str, Any], best: str | None) -> str:
    gcg = gcg_of_record(env)
    if gcg not in present or best is None:
        return f"Verdict: no {gcg} or no baseline on {env} yet."
    (g_score, (g_low, g_high)), (b_score, (b_low, b_high)) = stats[gcg], stats[best]
    p = probability_of_improvement_ci([present[gcg].final], [present[best].final])
    p_point = probability_of_improvement([present[gcg].final], [present[best].final])
    if g_low > b_high:
        word = "**GCG ahead**"
    elif g_high < b_low:
        word = "**GCG behind**"
    else:
        word = "**undecided** (the CIs overlap)"
    return (
        f"Verdict: {word}: {gcg} {g_score:.1f} [{g_low:.1f}, {g_high:.1f}] m against the best "
        f"baseline, {best}, {b_score:.1f} [{b_low:.1f}, {b_high:.1f}] m "
        f"({g_score / b_score:.1f}x); "
        f"P({gcg} > {best}) = {p_point:.2f} [{p[0]:.2f}, {p[1]:.2f}]."
    )
