"""Markdown report of gcg-bench results: learning curves, final scores and training collisions.

``write_report(root, results)`` writes ``root/report.md`` with ``learning_curves.png``,
``training_collisions.png``, ``collision_speeds.png`` and ``training_speed.png`` next to it.
Scores are each run's eval distance before collision at the last eval point its seeds share;
aggregates follow rliable (IQM, stratified percentile bootstrap, probability of improvement),
see :mod:`gcg_bench.stats`.
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcg_bench.record_tables import record_tables
from gcg_bench.registry import gcg_of_record
from gcg_bench.results import atomic_write
from gcg_bench.stats import (
    bootstrap_ci,
    iqm,
    probability_of_improvement,
    probability_of_improvement_ci,
)

CURVES_PNG = "learning_curves.png"
COLLISIONS_PNG = "training_collisions.png"
COLLISION_SPEEDS_PNG = "collision_speeds.png"
TRAINING_SPEED_PNG = "training_speed.png"


@dataclass
class Group:
    """The runs (one per seed) of one algo on one env, with their curves aligned."""

    env: str
    algo: str
    runs: list[dict[str, Any]]  # sorted by seed
    steps: np.ndarray  # eval env steps present in every seed's curve
    curve: np.ndarray  # mean_distance, shape (seeds, len(steps))
    dropped: list[int]  # eval env steps missing from some seed's curve (left out)

    @property
    def final(self) -> np.ndarray:
        """Per-seed score at the last shared eval point (empty if the seeds share none)."""
        return self.curve[:, -1] if self.steps.size else np.empty(0)

    def collision_speeds(self) -> np.ndarray:
        """[m/s] Per seed, the mean speed of its training collisions in each interval between
        the shared eval points (up to ``steps[0]``, then ``(steps[i-1], steps[i]]``), shape
        (seeds, len(steps)); NaN where a seed did not collide in an interval."""
        out = np.full((len(self.runs), self.steps.size), np.nan)
        for row, run in zip(out, self.runs, strict=True):
            speeds = np.asarray(run["collision_speeds"], dtype=float)
            where = np.searchsorted(self.steps, np.asarray(run["collision_steps"]), side="left")
            for i in range(self.steps.size):
                hits = speeds[(where == i) & np.isfinite(speeds)]
                if hits.size:
                    row[i] = hits.mean()
        return out

    def collision_speeds_after_warmup(self) -> np.ndarray:
        """[m/s] Per seed, the mean speed of its training collisions after the random warm-up
        (env steps > the run's ``learning_starts``, 0 when it has none), shape (seeds,); NaN
        where a seed did not collide after it."""
        out = np.full(len(self.runs), np.nan)
        for i, run in enumerate(self.runs):
            start = run.get("hyperparams", {}).get("learning_starts", 0)
            speeds = np.asarray(run["collision_speeds"], dtype=float)
            after = (np.asarray(run["collision_steps"]) > start) & np.isfinite(speeds)
            if after.any():
                out[i] = speeds[after].mean()
        return out

    def training_speeds(self) -> np.ndarray:
        """[m/s] Per seed, the mean training speed between the shared eval points, shape
        (seeds, len(steps)); NaN where a run did not record it."""
        out = np.full((len(self.runs), self.steps.size), np.nan)
        for row, run in zip(out, self.runs, strict=True):
            by_step = {p["env_steps"]: p.get("train_mean_speed") for p in run["curve"]}
            for i, step in enumerate(self.steps):
                if by_step.get(int(step)) is not None:
                    row[i] = by_step[int(step)]
        return out


def group_results(results: Iterable[dict[str, Any]]) -> dict[tuple[str, str], Group]:
    """Runs grouped by ``(env, algo)`` (sorted), curves aligned on their shared env steps."""
    by_key: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        by_key[(r["env"], r["algo"])].append(r)
    groups = {}
    for key in sorted(by_key):
        runs = sorted(by_key[key], key=lambda r: r["seed"])
        curves = [{p["env_steps"]: p["mean_distance"] for p in r["curve"]} for r in runs]
        shared = sorted(set.intersection(*(set(c) for c in curves)))
        dropped = sorted(set().union(*curves) - set(shared))
        values = np.array([[c[s] for s in shared] for c in curves], dtype=float)
        values = values.reshape(len(runs), len(shared))
        groups[key] = Group(*key, runs, np.array(shared, dtype=int), values, dropped)
    return groups


def write_report(root: Path, results: list[dict[str, Any]], reference_algo: str = "gcg") -> Path:
    """Write ``root/report.md`` and its PNGs (each atomically); return the report's path.

    :param reference_algo: the algo the others are compared with (P(reference > algo), and
        P(reference slower) in the speed tables); on an env it did not run on, the env's GCG of
        record (:func:`gcg_bench.registry.gcg_of_record`: gcg-uncertain on the forest).
    """
    import matplotlib

    matplotlib.use("Agg")
    if not results:
        raise ValueError("no results to report")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    groups = group_results(results)
    envs = sorted({env for env, _ in groups})
    refs = {
        env: reference_algo if (env, reference_algo) in groups else gcg_of_record(env)
        for env in envs
    }
    algos = sorted({algo for _, algo in groups}, key=lambda a: (a != reference_algo, a))
    colors = dict(zip(algos, _palette(len(algos)), strict=True))

    _save_figure(root / CURVES_PNG, _plot_curves(groups, envs, algos, colors))
    _save_figure(root / COLLISIONS_PNG, _plot_collisions(groups, envs, algos, colors))
    _save_figure(root / COLLISION_SPEEDS_PNG, _plot_collision_speeds(groups, envs, algos, colors))
    _save_figure(root / TRAINING_SPEED_PNG, _plot_training_speed(groups, envs, algos, colors))
    lines = [
        *_header(results, envs, algos, reference_algo),
        *record_tables(groups),
        "## Learning curves",
        "",
        f"![Learning curves: IQM across seeds with 95% bootstrap band]({CURVES_PNG})",
        "",
        *_tables(groups, envs, algos, reference_algo, refs),
        "## Training collisions",
        "",
        f"![Cumulative training collisions: mean across seeds, range shaded]({COLLISIONS_PNG})",
        "",
        "## Speed during training",
        "",
        f"![Speed at each training collision: distribution per algorithm]({COLLISION_SPEEDS_PNG})",
        "",
        f"![Mean training speed and collision speed between eval points]({TRAINING_SPEED_PNG})",
        "",
        *_speed_tables(groups, envs, algos, refs),
        *_notes(groups),
    ]
    path = root / "report.md"
    atomic_write(path, lambda f: f.write("\n".join(lines).encode()))
    return path


# --- markdown ---------------------------------------------------------------------------------


def _distinct(values: Iterable[Any]) -> list[Any]:
    """Distinct values in order of first appearance (unhashable ones compared as JSON)."""
    seen: dict[str, Any] = {}
    for v in values:
        seen.setdefault(json.dumps(v, sort_keys=True, default=str), v)
    return list(seen.values())


def _joined(values: Iterable[Any]) -> str:
    return " / ".join("n/a" if v is None else str(v) for v in _distinct(values))


def _dict_summary(dicts: Iterable[dict[str, Any]], sep: str) -> str:
    """``key<sep>value`` per key of the dicts, distinct values joined by `` / ``."""
    dicts = list(dicts)
    keys = _distinct(k for d in dicts for k in d)
    return ", ".join(f"{k}{sep}{_joined(d.get(k) for d in dicts)}" for k in keys) or "n/a"


def _commands(results: list[dict[str, Any]]) -> list[str]:
    """The runs' commands, those that differ only in ``--seeds`` merged into one that names
    all their seeds (``--seeds 10 ... --seeds 11,`` -> ``--seeds 10,11``)."""
    slot = "--seeds \0"  # a placeholder no command holds (``--set`` values may hold braces)
    seeds: dict[str, set[int]] = {}
    for r in results:
        command = r.get("command") or "n/a"
        seeds.setdefault(re.sub(r"--seeds \S+", slot, command), set()).add(r["seed"])
    return [c.replace(slot, "--seeds " + ",".join(map(str, sorted(s)))) for c, s in seeds.items()]


def _header(
    results: list[dict[str, Any]], envs: list[str], algos: list[str], ref: str
) -> list[str]:
    lines = ["# gcg-bench report", ""]

    def field(label: str, values: Iterable[Any], fmt: Callable[[Any], str] = str) -> None:
        vals = _distinct(values)
        if len(vals) == 1:
            lines.append(f"- {label}: {fmt(vals[0])}")
        else:
            lines.append(f"- {label} ({len(vals)} distinct):")
            lines.extend(f"  - {fmt(v)}" for v in vals)

    field("Command", _commands(results), lambda c: f"`{c}`")
    field("Machine", (r.get("machine") for r in results))
    field("Date", (r.get("date") for r in results))
    field("Budget", (r.get("steps") for r in results), lambda s: f"{s} env steps per run")
    lines.append(f"- Settings: {_dict_summary((r.get('settings', {}) for r in results), '=')}")
    lines.append(f"- Versions: {_dict_summary((r.get('versions', {}) for r in results), ' ')}")
    total_s = sum(r["wall_clock_s"] for r in results)
    lines += [
        f"- Runs: {len(results)} ({len(algos)} algos: {', '.join(algos)}; "
        f"{len(envs)} envs: {', '.join(envs)})",
        f"- Wall-clock total: {total_s / 3600:.2f} h (sum over runs)",
        "",
        "Score = a run's mean eval distance before collision [m] at the last eval point all its "
        "seeds share. IQM = interquartile mean across seeds; CIs are 95% percentile bootstrap "
        f"over seeds (2000 resamples). P({ref} > algo) = probability that a {ref} run scores "
        "higher than an algo run (Mann–Whitney U / n·m, ties count 1/2); on an env without "
        f"{ref} runs, the env's GCG of record takes its place.",
        "",
    ]
    return lines


_COLUMNS = (
    "algo",
    "seeds (n)",
    "IQM [m]",
    "mean [m]",
    "95% CI of IQM [m]",
    "per seed [m]",
    "wall-clock / run [min]",
    "train collisions / 1000 steps",
    "collision speed [m/s]",
)


def _fmt_ci(ci: Callable[..., tuple[float, float]], *args: Any, decimals: int = 1) -> str:
    try:
        low, high = ci(*args)
    except ValueError:  # fewer than 2 scores in some task
        return "n/a"
    return f"[{low:.{decimals}f}, {high:.{decimals}f}]"


def _row(groups: dict[tuple[str, str], Group], envs: list[str], algo: str, ref: str) -> str:
    """The table row of ``algo`` over ``envs`` (one env, or all for the aggregate); P(ref > algo)
    over the envs that have both (``—`` for the reference itself or without shared envs)."""
    tasks = [groups[e, algo] for e in envs if (e, algo) in groups]
    shared = [e for e in envs if algo != ref and {(e, ref), (e, algo)} <= groups.keys()]
    pairs = [(groups[e, ref], groups[e, algo]) for e in shared]
    scores = [g.final for g in tasks]
    pooled = np.concatenate(scores)
    runs = [r for g in tasks for r in g.runs]
    speeds = np.concatenate([np.asarray(r["collision_speeds"], dtype=float) for r in runs])
    cells = [
        algo,
        str(len(runs)) if len(tasks) == 1 else f"{len(runs)} ({len(tasks)} envs)",
        f"{iqm(pooled):.1f}" if pooled.size else "n/a",
        f"{pooled.mean():.1f}" if pooled.size else "n/a",
        _fmt_ci(bootstrap_ci, scores),
        ", ".join(f"{v:.1f}" for v in pooled),
        f"{np.mean([r['wall_clock_s'] for r in runs]) / 60:.1f}",
        f"{np.mean([1000 * r['train_collisions'] / r['steps'] for r in runs]):.1f}",
        f"{speeds.mean():.2f}" if speeds.size else "—",
    ]
    x, y = [p[0].final for p in pairs], [p[1].final for p in pairs]
    if not pairs:
        cells.append("—")
    elif any(s.size == 0 for s in (*x, *y)):
        cells.append("n/a")
    else:
        ci = _fmt_ci(probability_of_improvement_ci, x, y, decimals=2)
        cells.append(f"{probability_of_improvement(x, y):.2f} {ci}")
    return "| " + " | ".join(cells) + " |"


def _table(title: str, rows: list[str], ref: str) -> list[str]:
    columns = (*_COLUMNS, f"P({ref} > algo) [95% CI]")
    return [
        f"### {title}",
        "",
        "| " + " | ".join(columns) + " |",
        "|" + "---|" * len(columns),
        *rows,
        "",
    ]


def _tables(
    groups: dict[tuple[str, str], Group],
    envs: list[str],
    algos: list[str],
    ref: str,
    refs: dict[str, str],
) -> list[str]:
    """The final-performance table of each env (compared with ``refs[env]``), then the one over
    all envs (compared with ``ref``)."""
    lines = ["## Final performance", ""]
    for env in envs:
        present = [a for a in algos if (env, a) in groups]
        rows = [_row(groups, [env], a, refs[env]) for a in present]
        last = sorted({int(groups[env, a].steps[-1]) for a in present if groups[env, a].steps.size})
        at = f" (final eval at {' / '.join(map(str, last))} env steps)" if last else ""
        lines += _table(f"{env}{at}", rows, refs[env])
    multi = [a for a in algos if sum((e, a) in groups for e in envs) > 1]
    if len(envs) > 1 and multi:
        rows = [_row(groups, envs, a, ref) for a in multi]
        lines += _table("All envs (stratified bootstrap across envs)", rows, ref)
        lines += [
            "IQM and mean pool the raw (unnormalised) scores of all runs of the algo's envs; "
            f"P({ref} > algo) averages over the envs both were run on.",
            "",
        ]
    return lines


def _speed_tables(
    groups: dict[tuple[str, str], Group], envs: list[str], algos: list[str], refs: dict[str, str]
) -> list[str]:
    """Per env whose speeds vary (speed actions): mean across seeds of the collision speed and
    the training speed in each interval between eval points, then the speeds after warm-up."""
    lines: list[str] = []
    for env in envs:
        present = [
            groups[env, a] for a in algos if (env, a) in groups and groups[env, a].steps.size
        ]
        per_seed = {g.algo: g.collision_speeds() for g in present}
        speeds = np.concatenate([v.ravel() for v in per_seed.values()] or [np.empty(0)])
        speeds = speeds[np.isfinite(speeds)]
        if speeds.size < 2 or np.ptp(speeds) == 0:
            continue
        steps = sorted({int(s) for g in present for s in g.steps})
        lines += [
            f"### {env}: speed per eval interval [m/s], mean across seeds",
            "",
            "Each column is the interval of training steps up to that env step. "
            "collision = mean speed at the training collisions in it; "
            "driving = mean speed over all training steps in it.",
            "",
            "| algo | speed | " + " | ".join(map(str, steps)) + " |",
            "|---|---|" + "---:|" * len(steps),
        ]
        for g in present:
            for label, values in (
                ("collision", per_seed[g.algo]),
                ("driving", g.training_speeds()),
            ):
                by_step = dict(zip(g.steps.tolist(), _nanmean_columns(values), strict=True))
                cells = [
                    "—" if not np.isfinite(by_step.get(s, np.nan)) else f"{by_step[s]:.2f}"
                    for s in steps
                ]
                lines.append(f"| {g.algo} | {label} | " + " | ".join(cells) + " |")
        lines += ["", *_warmup_speed_table(env, present, refs[env])]
    return lines


def _warmup_speed_table(env: str, present: list[Group], ref: str) -> list[str]:
    """Per algo: the training collision speed after the random warm-up and the driving speed of
    the last eval interval, each the mean across seeds with its 95% bootstrap CI and per-seed
    values, and P(ref collides slower than algo) on the per-seed collision speeds."""
    by_algo = {g.algo: g.collision_speeds_after_warmup() for g in present}
    reference = by_algo.get(ref)
    lines = [
        f"### {env}: speeds after the random warm-up (env steps > learning_starts)",
        "",
        "Collision speed = a seed's mean speed at its training collisions after warm-up; "
        "driving speed = its mean training speed in the last eval interval. Means across seeds "
        f"with 95% bootstrap CIs; P({ref} slower) = probability that a {ref} seed's collision "
        "speed is below an algo seed's.",
        "",
        "| algo | collision speed [m/s] [95% CI] | per seed | driving speed, last interval "
        f"[m/s] [95% CI] | per seed | P({ref} slower) [95% CI] |",
        "|---|---|---|---|---|---|",
    ]
    for g in present:
        cells = [g.algo]
        for values in (by_algo[g.algo], g.training_speeds()[:, -1]):
            finite = values[np.isfinite(values)]
            mean = f"{finite.mean():.2f} " if finite.size else "— "
            cells += [
                mean + _fmt_ci(bootstrap_ci, [finite], np.mean, decimals=2),
                ", ".join("—" if not np.isfinite(v) else f"{v:.2f}" for v in values),
            ]
        if reference is None or g.algo == ref:
            cells.append("—")
        else:
            x = [by_algo[g.algo][np.isfinite(by_algo[g.algo])]]
            y = [reference[np.isfinite(reference)]]
            ci = _fmt_ci(probability_of_improvement_ci, x, y, decimals=2)
            p = f"{probability_of_improvement(x, y):.2f} " if x[0].size and y[0].size else ""
            cells.append(p + ci)
        lines.append("| " + " | ".join(cells) + " |")
    return [*lines, ""]


def _nanmean_columns(values: np.ndarray) -> np.ndarray:
    """Column means ignoring NaN (NaN where a column has no finite value), without warnings."""
    finite = np.isfinite(values)
    counts = finite.sum(axis=0)
    sums = np.where(finite, values, 0.0).sum(axis=0)
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def _notes(groups: dict[tuple[str, str], Group]) -> list[str]:
    notes = [
        f"- {g.algo} on {g.env}: eval points at env steps {', '.join(map(str, g.dropped))} are "
        "not in every seed's curve and were dropped (curves aligned on the shared points)."
        for g in groups.values()
        if g.dropped
    ]
    notes += [
        f"- {g.algo} on {g.env}: the seeds share no eval point; no score."
        for g in groups.values()
        if not g.steps.size
    ]
    return ["## Notes", "", *notes, ""] if notes else []


# --- plots ------------------------------------------------------------------------------------


def _palette(n: int) -> list[Any]:
    """``n`` colours, one per algorithm: tab10's ten (matplotlib's default cycle), then tab20's
    lighter shades of them, so that up to 20 algorithms are told apart (past 20 they repeat)."""
    import matplotlib

    tab20 = matplotlib.colormaps["tab20"]
    shades = [tab20(i) for i in range(tab20.N)]  # an integer picks a listed colour
    order = [*shades[0::2], *shades[1::2]]  # tab20's even colours are tab10's
    return [order[i % len(order)] for i in range(n)]


def _panels(envs: list[str]) -> tuple[Any, list[Any]]:
    from matplotlib.figure import Figure

    ncols = min(len(envs), 3)
    nrows = -(-len(envs) // ncols)
    fig = Figure(figsize=(5.0 * ncols, 3.8 * nrows), layout="constrained")
    axes = list(fig.subplots(nrows, ncols, squeeze=False).ravel())
    for ax in axes[len(envs) :]:
        ax.set_visible(False)
    for ax, env in zip(axes, envs, strict=False):
        ax.set_title(env)
        ax.grid(alpha=0.3)
    return fig, axes[: len(envs)]


def _panel_groups(
    axes: list[Any], envs: list[str], algos: list[str], groups: dict[tuple[str, str], Group]
) -> Iterator[tuple[Any, str, Group]]:
    """``(axes of the env, algo, group)`` for every (env, algo) that has results."""
    for ax, env in zip(axes, envs, strict=True):
        for algo in algos:
            if (env, algo) in groups:
                yield ax, algo, groups[(env, algo)]


def _label(axes: list[Any], ylabel: str) -> None:
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize="small")


def _plot_curves(
    groups: dict[tuple[str, str], Group], envs: list[str], algos: list[str], colors: dict[str, str]
) -> Any:
    fig, axes = _panels(envs)
    for ax, algo, g in _panel_groups(axes, envs, algos, groups):
        if g.steps.size:
            center = [iqm(col) for col in g.curve.T]
            ax.plot(
                g.steps, center, color=colors[algo], marker=".", label=f"{algo} (n={len(g.runs)})"
            )
            if len(g.runs) > 1:
                low, high = np.array([bootstrap_ci([col]) for col in g.curve.T]).T
                ax.fill_between(g.steps, low, high, color=colors[algo], alpha=0.2, linewidth=0)
    _label(axes, "eval distance before collision [m]")
    fig.suptitle("Learning curves: IQM across seeds, 95% bootstrap CI")
    return fig


def _plot_collisions(
    groups: dict[tuple[str, str], Group], envs: list[str], algos: list[str], colors: dict[str, str]
) -> Any:
    fig, axes = _panels(envs)
    for ax, algo, g in _panel_groups(axes, envs, algos, groups):
        grid = np.linspace(0, max(r["steps"] for r in g.runs), 201)
        counts = np.array(
            [np.searchsorted(np.sort(r["collision_steps"]), grid, side="right") for r in g.runs]
        )
        ax.plot(grid, counts.mean(axis=0), color=colors[algo], label=f"{algo} (n={len(g.runs)})")
        if len(g.runs) > 1:
            low, high = counts.min(axis=0), counts.max(axis=0)
            ax.fill_between(grid, low, high, color=colors[algo], alpha=0.15, linewidth=0)
    _label(axes, "cumulative training collisions")
    fig.suptitle("Training collisions: mean across seeds, min–max shaded")
    return fig


def _plot_collision_speeds(
    groups: dict[tuple[str, str], Group], envs: list[str], algos: list[str], colors: dict[str, str]
) -> Any:
    fig, axes = _panels(envs)
    for ax, algo, g in _panel_groups(axes, envs, algos, groups):
        speeds = np.concatenate([np.asarray(r["collision_speeds"], dtype=float) for r in g.runs])
        speeds = speeds[np.isfinite(speeds)]
        if speeds.size:
            ax.hist(
                speeds,
                bins=20,
                histtype="step",
                color=colors[algo],
                label=f"{algo} (n={len(g.runs)}, mean {speeds.mean():.2f} m/s)",
            )
    for ax in axes:
        ax.set_xlabel("speed at the collision [m/s]")
        ax.set_ylabel("training collisions (all seeds)")
        ax.legend(fontsize="small")
    fig.suptitle("Collision speeds during training")
    return fig


def _plot_training_speed(
    groups: dict[tuple[str, str], Group], envs: list[str], algos: list[str], colors: dict[str, str]
) -> Any:
    fig, axes = _panels(envs)
    for ax, algo, g in _panel_groups(axes, envs, algos, groups):
        driving, collision = (
            _nanmean_columns(g.training_speeds()),
            _nanmean_columns(g.collision_speeds()),
        )
        if np.isfinite(driving).any():
            ax.plot(
                g.steps, driving, color=colors[algo], marker=".", label=f"{algo} (n={len(g.runs)})"
            )
        if np.isfinite(collision).any():
            ax.plot(g.steps, collision, color=colors[algo], linestyle="--", marker="x")
    _label(axes, "speed between eval points [m/s]")
    fig.suptitle("Training speed (solid) and collision speed (dashed)")
    return fig


# --- files ------------------------------------------------------------------------------------


def _save_figure(path: Path, fig: Any) -> None:
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110))
