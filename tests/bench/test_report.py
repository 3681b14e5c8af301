"""gcg_bench.stats (IQM, stratified bootstrap, probability of improvement) and the report."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from gcg_bench.report import group_results, write_report
from gcg_bench.stats import (
    bootstrap_ci,
    iqm,
    probability_of_improvement,
    probability_of_improvement_ci,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# --- stats ------------------------------------------------------------------------------------


def test_iqm_is_the_25_percent_trimmed_mean_of_the_flattened_scores():
    assert iqm([1, 2, 3, 4, 100]) == 3.0  # 1 and 100 cut
    assert iqm([[7, 0, 5], [1, 6, 2], [4, 3, 9]]) == 4.0  # flattened 0..7, 9: mean of 2..6
    assert iqm([1, 2, 3]) == 2.0  # 3 scores: nothing cut
    np.testing.assert_allclose(
        iqm(np.array([[1, 2, 3, 4, 100], [0, 0, 1, 1, 1]]), axis=-1), [3, 2 / 3]
    )


def test_bootstrap_ci_contains_the_iqm_and_stays_within_the_scores():
    scores = [1.0, 2.0, 3.0, 4.0, 100.0]
    low, high = bootstrap_ci([scores])
    assert 1.0 <= low < 3.0 < high <= 100.0
    assert bootstrap_ci([scores]) == (low, high)  # seeded: reproducible
    assert bootstrap_ci([scores], seed=1) != (low, high)
    low50, high50 = bootstrap_ci([scores], confidence=0.5)
    assert low <= low50 < high50 <= high


def test_bootstrap_ci_takes_other_reductions():
    low, high = bootstrap_ci([[1.0, 2.0, 3.0, 4.0, 100.0]], statistic=np.mean)
    assert low < 22.0 < high  # the mean, which the outlier pulls up (unlike the IQM)
    assert high > 50.0


def test_identical_scores_give_a_degenerate_interval_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert bootstrap_ci([[3.0, 3.0, 3.0]]) == (3.0, 3.0)
        assert bootstrap_ci([[3.0, 3.0], [7.0, 7.0]]) == (5.0, 5.0)
        assert probability_of_improvement_ci([[2.0, 2.0]], [[2.0, 2.0, 2.0]]) == (0.5, 0.5)


def test_stratified_bootstrap_never_mixes_tasks():
    a, b = np.zeros(4), np.full(4, 10.0)
    assert bootstrap_ci([a, b]) == (5.0, 5.0)  # every resample holds 4 zeros and 4 tens
    low, high = bootstrap_ci([np.concatenate([a, b])])  # one task: resamples do mix
    assert low < 5.0 < high


def test_too_few_scores_are_rejected_with_the_task_and_count():
    with pytest.raises(ValueError, match=r"task 1 has 1 score\(s\)"):
        bootstrap_ci([[1.0, 2.0], [3.0]])
    with pytest.raises(ValueError, match="no tasks"):
        bootstrap_ci([])
    with pytest.raises(ValueError, match="non-finite"):
        bootstrap_ci([[1.0, np.nan]])
    with pytest.raises(ValueError, match=r"task 0: y has 1 score\(s\)"):
        probability_of_improvement_ci([[1.0, 2.0]], [[3.0]])
    with pytest.raises(ValueError, match="2 tasks but y has 1"):
        probability_of_improvement([[1.0], [2.0]], [[3.0]])


def test_probability_of_improvement_counts_wins_and_half_ties():
    assert probability_of_improvement([[5.0, 6.0, 7.0]], [[1.0, 2.0]]) == 1.0
    assert probability_of_improvement([[1.0, 2.0]], [[5.0, 6.0, 7.0]]) == 0.0
    assert probability_of_improvement([[1.0, 2.0, 3.0]], [[1.0, 2.0, 3.0]]) == 0.5
    # x=1: ½ vs y=1; x=2: ½+½+1; x=2: same; x=3: 3 wins -> 7.5 of 4·3 pairs
    assert probability_of_improvement([[1, 2, 2, 3]], [[2, 2, 1]]) == 7.5 / 12
    # averaged over tasks, not pooled: (1 + 0.5) / 2
    assert probability_of_improvement([[9, 9], [1, 2]], [[0, 0, 0], [1, 2]]) == 0.75


def test_probability_of_improvement_matches_brute_force_pair_counting():
    rng = np.random.default_rng(3)
    x, y = rng.integers(0, 4, 7), rng.integers(0, 4, 5)  # small integers: many ties
    pairs = [(xi > yi) + 0.5 * (xi == yi) for xi in x for yi in y]
    assert probability_of_improvement([x], [y]) == pytest.approx(np.mean(pairs))
    assert probability_of_improvement([x], [y]) == pytest.approx(
        sps.mannwhitneyu(x, y).statistic / (x.size * y.size)
    )


def test_probability_of_improvement_ci():
    assert probability_of_improvement_ci([[5.0, 6.0, 7.0]], [[1.0, 2.0]]) == (1.0, 1.0)
    x, y = [[1.0, 3.0, 5.0, 7.0], [2.0, 4.0, 6.0]], [[2.0, 4.0, 6.0], [1.0, 3.0, 5.0, 7.0]]
    p = probability_of_improvement(x, y)
    low, high = probability_of_improvement_ci(x, y)
    assert 0.0 <= low < p < high <= 1.0


# --- report -----------------------------------------------------------------------------------

STEPS = [1000, 2000, 3000]
# (env, algo) -> final mean_distance per seed; the earlier eval points are a fraction of it
FINALS = {
    ("EnvA-v0", "gcg"): [10.0, 20.0, 30.0],  # IQM 20.0 (3 seeds: nothing trimmed)
    ("EnvA-v0", "dqn"): [1.0, 2.0, 3.0],  # IQM 2.0; P(gcg > dqn) = 1
    ("EnvB-v0", "gcg"): [40.0, 50.0, 60.0],  # IQM 50.0
    ("EnvB-v0", "dqn"): [5.0, 50.0, 71.0],  # IQM 42.0; P(gcg > dqn) = (1 + 1.5 + 2) / 9 = 0.5
}


def make_run(env: str, algo: str, seed: int, final: float, steps: list[int] = STEPS) -> dict:
    collisions = [100 * (i + 1) for i in range(seed + 2)]  # seed + 2 collisions
    return {
        "schema": "gcg-bench/1",
        "status": "complete",
        "algo": algo,
        "env": env,
        "seed": seed,
        "steps": 3000,
        "hyperparams": {},
        "settings": {"eval_every": 1000, "eval_episodes": 2},
        "versions": {"gcg-nav": "0.1.0", "torch": "2.4.0" if seed else "2.3.0"},
        "machine": "test box, 2 cores",
        "date": "2026-12-13",
        "command": f"gcg-bench run --algo {algo} --env {env}",
        "wall_clock_s": 600.0,
        "curve": [
            {
                "env_steps": s,
                "wall_clock_s": 1.0 * s,
                "mean_distance": final * s / steps[-1],
                "distances": [final * s / steps[-1]] * 2,
                "train_collisions": 1,
                "train_mean_speed": 1.0 + seed + s / steps[-1],
            }
            for s in steps
        ],
        "train_collisions": len(collisions),
        "collision_steps": collisions,
        "collision_speeds": [0.5 + seed] * len(collisions),
    }


def synthetic_results() -> list[dict]:
    return [
        make_run(env, algo, seed, final)
        for (env, algo), finals in FINALS.items()
        for seed, final in enumerate(finals)
    ]


def table_row(report: str, section: str, algo: str) -> list[str]:
    """The cells of ``algo``'s row in the table under the ``### section...`` heading."""
    body = report.split(f"### {section}", 1)[1].split("\n#", 1)[0]
    rows = [line for line in body.splitlines() if line.startswith(f"| {algo} |")]
    assert len(rows) == 1, body
    return [cell.strip() for cell in rows[0].strip("|").split("|")]


def test_group_results_aligns_curves_on_the_shared_env_steps():
    runs = [
        make_run("EnvA-v0", "gcg", 0, 30.0),
        make_run("EnvA-v0", "gcg", 1, 80.0, steps=[1000, 2000, 3000, 4000]),  # one extra point
        make_run("EnvA-v0", "gcg", 2, 45.0, steps=[1000, 3000]),  # one missing point
    ]
    (group,) = group_results(runs).values()
    assert group.steps.tolist() == [1000, 3000]
    assert group.dropped == [2000, 4000]
    np.testing.assert_allclose(group.final, [30.0, 60.0, 45.0])  # seed 1 at 3000, not 4000
    np.testing.assert_allclose(group.curve[:, 0], [10.0, 20.0, 15.0])


def test_write_report_tables_plots_and_header(tmp_path):
    path = write_report(tmp_path, synthetic_results(), reference_algo="gcg")
    assert path == tmp_path / "report.md"
    report = path.read_text()
    pngs = [
        "collision_speeds.png",
        "learning_curves.png",
        "training_collisions.png",
        "training_speed.png",
    ]
    for png in pngs:
        assert (tmp_path / png).read_bytes()[:8] == PNG_MAGIC
        assert f"]({png})" in report  # relative image link
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*pngs, "report.md"])
    # no temporary files left behind

    gcg_a, dqn_a = table_row(report, "EnvA-v0", "gcg"), table_row(report, "EnvA-v0", "dqn")
    assert gcg_a[1:4] == ["3", "20.0", "20.0"]
    assert gcg_a[-1] == "—"  # no P(gcg > gcg)
    assert dqn_a[1:4] == ["3", "2.0", "2.0"]
    assert dqn_a[-1] == "1.00 [1.00, 1.00]"
    low, high = (float(v) for v in dqn_a[4].strip("[]").split(","))
    assert 1.0 <= low < 2.0 < high <= 3.0
    # per seed; minutes; (2+3+4)/3 collisions in 3000 steps; pooled speeds 15.5/9
    assert dqn_a[5:9] == ["1.0, 2.0, 3.0", "10.0", "1.0", "1.72"]

    dqn_b = table_row(report, "EnvB-v0", "dqn")
    assert dqn_b[2:4] == ["42.0", "42.0"]
    assert dqn_b[-1].startswith("0.50 [")
    assert table_row(report, "EnvB-v0", "gcg")[2] == "50.0"

    # all envs: gcg pools 10..60 -> IQM of 20, 30, 40, 50 = 35; dqn pools 1, 2, 3, 5, 50, 71 -> 15
    gcg_all, dqn_all = table_row(report, "All envs", "gcg"), table_row(report, "All envs", "dqn")
    assert gcg_all[1:3] == ["6 (2 envs)", "35.0"]
    assert dqn_all[1:3] == ["6 (2 envs)", "15.0"]
    assert dqn_all[-1].startswith("0.75 [")  # mean of 1.0 and 0.5

    assert "P(gcg > algo)" in report
    assert "3000 env steps per run" in report
    assert "- Machine: test box, 2 cores" in report
    assert "- Command (4 distinct):" in report
    assert "`gcg-bench run --algo dqn --env EnvB-v0`" in report
    assert "torch 2.3.0 / 2.4.0" in report and "eval_episodes=2" in report
    assert "Wall-clock total: 2.00 h" in report  # 12 runs × 10 min
    assert "## Notes" not in report  # curves all aligned


def test_the_header_merges_commands_that_differ_only_in_their_seeds(tmp_path):
    results = synthetic_results()
    for r in results:
        r["command"] = f"gcg-bench run --algos {r['algo']} --envs {r['env']} --seeds {r['seed']},"
    alone, plain = results[0], results[1]
    alone["command"] += " --set gcg.planner_kwargs={hold: 2}"  # alone: one seed
    plain["command"] = "gcg-bench run --steps 3000"  # no --seeds: kept as it is
    report = write_report(tmp_path, results, reference_algo="gcg").read_text()
    assert "- Command (6 distinct):" in report  # 2 algos x 2 envs, and the two above
    assert f"`gcg-bench run --algos {alone['algo']} --envs {alone['env']} --seeds " in report
    assert f"--seeds {alone['seed']} --set gcg.planner_kwargs={{hold: 2}}`" in report
    assert "`gcg-bench run --steps 3000`" in report
    for env in ("EnvA-v0", "EnvB-v0"):
        for algo in ("gcg", "dqn"):
            seeds = [r["seed"] for r in results[2:] if (r["env"], r["algo"]) == (env, algo)]
            listed = ",".join(map(str, sorted(seeds)))
            assert f"`gcg-bench run --algos {algo} --envs {env} --seeds {listed}`" in report


def test_write_report_single_env_other_reference_and_dropped_points(tmp_path):
    runs = [make_run("EnvA-v0", "dqn", s, f) for s, f in enumerate([1.0, 2.0, 3.0, 4.0, 100.0])]
    runs[0] = make_run("EnvA-v0", "dqn", 0, 1.0, steps=[1000, 1500, 2000, 3000])
    report = write_report(tmp_path / "out", runs).read_text()  # reference gcg absent
    assert table_row(report, "EnvA-v0", "dqn")[1:4] == ["5", "3.0", "22.0"]
    assert table_row(report, "EnvA-v0", "dqn")[-1] == "—"
    assert "All envs" not in report
    assert "eval points at env steps 1500 are not in every seed's curve" in report


def test_speed_per_eval_interval_against_hand_computed_means(tmp_path):
    a = make_run("EnvS-v0", "gcg-speed", 0, 10.0)  # eval points at 1000, 2000, 3000
    a["collision_steps"] = [500, 1000, 1500, 2600, 3500]  # 3500: after the last eval point
    a["collision_speeds"] = [1.0, 2.0, 3.0, 4.0, 9.0]
    b = make_run("EnvS-v0", "gcg-speed", 1, 20.0)
    b["collision_steps"], b["collision_speeds"] = [10, 2999], [3.0, float("nan")]
    (group,) = group_results([a, b]).values()
    np.testing.assert_allclose(
        group.collision_speeds(), [[1.5, 3.0, 4.0], [3.0, np.nan, np.nan]], equal_nan=True
    )
    np.testing.assert_allclose(
        group.training_speeds(), [[seed + 1 + k / 3 for k in (1, 2, 3)] for seed in (0, 1)]
    )
    report = write_report(tmp_path, [a, b]).read_text()
    body = report.split("### EnvS-v0: speed per eval interval", 1)[1]
    assert "| gcg-speed | collision | 2.25 | 3.00 | 4.00 |" in body  # seed 1 only in the 1st
    assert "| gcg-speed | driving | 1.83 | 2.17 | 2.50 |" in body


def test_no_speed_table_when_every_collision_has_the_same_speed(tmp_path):
    runs = [make_run("EnvA-v0", "dqn", s, 5.0) for s in range(2)]
    for r in runs:
        r["collision_speeds"] = [2.0] * len(r["collision_steps"])
    assert "speed per eval interval" not in write_report(tmp_path, runs).read_text()


def test_speeds_after_warmup_against_hand_computed_means(tmp_path):
    runs = []
    for algo, speeds in (("gcg-uncertain", [1.0, 2.0, 3.0]), ("gcg-speed", [4.0, 5.0, 6.0])):
        for seed in range(2):
            run = make_run("EnvS-v0", algo, seed, 10.0)
            run["hyperparams"] = {"learning_starts": 1000}
            run["collision_steps"] = [500, 1000, 1500, 2600]  # the first two in the warm-up
            run["collision_speeds"] = [9.0, 9.0, speeds[seed], speeds[seed + 1]]
            runs.append(run)
    group = group_results(runs)["EnvS-v0", "gcg-uncertain"]
    np.testing.assert_allclose(group.collision_speeds_after_warmup(), [1.5, 2.5])
    report = write_report(tmp_path, runs, reference_algo="gcg-uncertain").read_text()
    section = "EnvS-v0: speeds after the random warm-up"
    uncertain = table_row(report, section, "gcg-uncertain")
    speed = table_row(report, section, "gcg-speed")
    assert uncertain[1].startswith("2.00 [1.50, 2.50]") and uncertain[2] == "1.50, 2.50"
    assert speed[1].startswith("5.00 [4.50, 5.50]") and speed[2] == "4.50, 5.50"
    assert uncertain[4] == "2.00, 3.00"  # driving speed of the last interval, per seed
    assert uncertain[-1] == "—"
    assert speed[-1] == "1.00 [1.00, 1.00]"  # every gcg-uncertain seed collides slower


def test_an_env_without_the_reference_is_compared_with_its_gcg_of_record(tmp_path):
    runs = [make_run("GCGForest3D-v0", "gcg-uncertain", s, 10.0 + s) for s in range(2)]
    runs += [make_run("GCGForest3D-v0", "ppo", s, 1.0 + s) for s in range(2)]
    runs += [
        make_run("GCGHallway-v0", a, s, f + s)
        for a, f in (("gcg", 5.0), ("ppo", 50.0))
        for s in range(2)
    ]
    report = write_report(tmp_path, runs).read_text()  # reference gcg: absent on the forest
    forest = report.split("### GCGForest3D-v0 (final eval", 1)[1].split("\n#", 1)[0]
    assert "P(gcg-uncertain > algo)" in forest
    assert table_row(report, "GCGForest3D-v0 (final eval", "ppo")[-1] == "1.00 [1.00, 1.00]"
    assert table_row(report, "GCGHallway-v0 (final eval", "ppo")[-1] == "0.00 [0.00, 0.00]"
    warmup = table_row(report, "GCGForest3D-v0: speeds after", "ppo")
    assert warmup[-1].startswith("0.50 [")  # gcg-uncertain's and ppo's seeds: the same speeds


def test_the_tables_of_record_bold_the_best_baseline_and_give_a_verdict():
    from gcg_bench.record_tables import record_tables
    from gcg_bench.report import group_results

    finals = {
        ("EnvA-v0", "gcg"): [10.0, 20.0, 30.0],
        ("EnvA-v0", "gcg-nstep"): [90.0, 95.0, 99.0],  # a GCG preset: never the best baseline
        ("EnvA-v0", "scripted"): [80.0, 80.0, 80.0],  # a reference line: neither
        ("EnvA-v0", "dqn"): [1.0, 2.0, 3.0],
        ("EnvA-v0", "ppo"): [4.0, 5.0, 6.0],  # the best baseline: GCG ahead (CIs apart)
        ("EnvB-v0", "gcg"): [40.0, 50.0, 60.0],
        ("EnvB-v0", "ppo"): [5.0, 50.0, 71.0],  # overlapping CIs: undecided
        ("EnvC-v0", "gcg"): [1.0, 2.0, 3.0],
        ("EnvC-v0", "sac"): [40.0, 50.0, 60.0],  # GCG behind
    }
    runs = [make_run(e, a, s, f) for (e, a), fs in finals.items() for s, f in enumerate(fs)]
    text = "\n".join(record_tables(group_results(runs)))
    section_a = text.split("### GCG-Nav 50k: EnvA-v0")[1].split("###")[0]
    assert "| **ppo** | **5.0 [4.0, 6.0]** | 0-2 | 3000 | 10.0 (test box) |" in section_a
    assert "**gcg-nstep**" not in section_a
    assert "**scripted**" not in section_a and "**dqn**" not in section_a
    assert "Verdict: **GCG ahead**: gcg 20.0 [10.0, 30.0] m against the best baseline, ppo" in text
    assert "P(gcg > ppo) = 1.00 [1.00, 1.00]" in section_a
    section_b = text.split("### GCG-Nav 50k: EnvB-v0")[1].split("###")[0]
    assert "**undecided** (the CIs overlap)" in section_b
    assert "**GCG behind**" in text.split("### GCG-Nav 50k: EnvC-v0")[1]


def test_each_algorithm_of_a_report_has_its_own_colour_up_to_twenty():
    import matplotlib.colors as mcolors

    from gcg_bench.report import _palette

    colours = [mcolors.to_hex(c) for c in _palette(20)]
    assert len(set(colours)) == 20  # C0-C9 alone would repeat from the eleventh algorithm
    assert colours[:10] == [mcolors.to_hex(f"C{i}") for i in range(10)]  # matplotlib's default


def test_report_reads_several_folders_and_refuses_a_run_found_twice(tmp_path, capsys):
    from gcg_bench.cli import main

    def write(folder: Path, env: str, algo: str, seed: int, final: float) -> None:
        path = folder / env / algo / f"seed_{seed}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(make_run(env, algo, seed, final)))

    new, old = tmp_path / "new", tmp_path / "old"
    for seed, final in enumerate([10.0, 20.0, 30.0]):
        write(old, "EnvA-v0", "gcg", seed, final)
        write(new, "EnvA-v0", "dqn", seed, final / 10)
    assert main(["report", str(tmp_path / "out"), str(new), str(old)]) == 0
    text = (tmp_path / "out" / "report.md").read_text()
    assert "### GCG-Nav 50k: EnvA-v0" in text and "**GCG ahead**" in text
    write(new, "EnvA-v0", "gcg", 0, 10.0)  # the same run in both folders
    with pytest.raises(SystemExit):
        main(["report", str(new), str(old)])
    assert "1 runs are in more than one folder" in capsys.readouterr().err
