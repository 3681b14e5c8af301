"""gcg-bench end to end on tiny budgets: run, skip, resume after a kill, corrupt files, report."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import torch

from gcg_bench.cli import _parser, _seed_list, _seed_text, main
from gcg_bench.results import CorruptResultError, load_results, result_path

# A few hundred steps: GCG plans with 8 samples, everything learns after 50 steps.
TINY = [
    "--eval-episodes", "1", "--eval-max-steps", "30", "--threads", "1",
    "--set", "gcg.num_samples=8", "--set", "gcg.learning_starts=50",
    "--set", "gcg.buffer_size=2000",
]  # fmt: skip
DQN = ["--set", "dqn.learning_starts=50", "--set", "dqn.buffer_size=2000"]


def _run(out: Path, *args: str) -> int:
    return main(["run", "--out", str(out), "--envs", "GCGHallwayDiscrete-v0", *TINY, *args])


def test_list_shows_every_algo_and_env(capsys):
    assert main(["list"]) == 0
    text = capsys.readouterr().out
    for name in ("gcg", "gcg-double-q", "gcg-nstep", "dqn", "dqn-nstep", "ppo"):
        assert f"  {name} " in text
    for env_id in (
        "GCGHallwayDiscrete-v0",
        "GCGHallway-v0",
        "GCGHallway-v0-speed",
        "highway-fast-v0",
    ):
        assert env_id in text
    assert "collision key 'crashed'" in text


def test_two_algos_two_seeds_run_skip_and_report(tmp_path, capsys):
    args = ["--algos", "gcg,dqn", "--n-seeds", "2", "--steps", "120", "--eval-every", "60"]
    assert _run(tmp_path, *args, *DQN, "--workers", "2") == 0
    results = load_results(tmp_path)
    cpu_kind = torch.backends.cpu.get_cpu_capability()
    assert [(r["algo"], r["seed"]) for r in results] == [
        ("dqn", 0), ("dqn", 1), ("gcg", 0), ("gcg", 1)
    ]  # fmt: skip
    for r in results:
        assert [p["env_steps"] for p in r["curve"]] == [60, 120]
        assert all(len(p["distances"]) == 1 and p["mean_distance"] > 0 for p in r["curve"])
        assert r["train_collisions"] == len(r["collision_steps"]) == len(r["collision_speeds"])
        assert r["train_collisions"] > 0  # random driving in the hallway collides
        assert all(0 < s <= 120 for s in r["collision_steps"])
        assert all(0 < p["train_mean_speed"] <= 2.0 + 1e-9 for p in r["curve"])  # 2 m/s car
        assert r["versions"]["stable-baselines3"] and r["command"].startswith("gcg-bench")
        assert r["machine"].split(",")[0].endswith(f"({cpu_kind})")  # e.g. "AMD EPYC (AVX2)"
    assert results[2]["hyperparams"]["num_samples"] == 8  # --set reached the run
    from gcg_agent import GCG

    model = GCG.load(result_path(tmp_path, "GCGHallwayDiscrete-v0", "gcg", 1).with_suffix(".zip"))
    assert model.num_timesteps == 120 and model.num_samples == 8
    capsys.readouterr()
    assert _run(tmp_path, *args, *DQN) == 0  # the same command again runs nothing
    plan = capsys.readouterr().out.splitlines()[0]
    assert plan == (
        "4 runs (algos gcg,dqn x envs GCGHallwayDiscrete-v0 x seeds 0,1, 120 steps each): "
        "4 complete (skipped), 0 to resume, 0 new; backend local, 1 workers"
    )
    assert main(["report", str(tmp_path)]) == 0
    report = (tmp_path / "report.md").read_text()
    assert "GCGHallwayDiscrete-v0" in report and "P(gcg > algo)" in report
    assert (tmp_path / "learning_curves.png").read_bytes()[:4] == b"\x89PNG"


def test_uncertainty_algos_run_on_the_speed_env(tmp_path):
    """gcg-uncertain / gcg-speed: ensembles on GCGHallway-v0 with a speed command, speed_range
    read from the env's config; the training speeds vary within [0.5, 4] m/s."""
    tiny = [f"{a}.{k}" for a in ("gcg-uncertain", "gcg-speed") for k in (
        "num_samples=8", "learning_starts=50", "buffer_size=2000", "ensemble_size=2",
        "mc_samples=2",
    )]  # fmt: skip
    sets = [arg for item in tiny for arg in ("--set", item)]
    argv = ["run", "--out", str(tmp_path), "--envs", "GCGHallway-v0-speed", "--algos",
            "gcg-uncertain,gcg-speed", "--seeds", "0", "--steps", "100", "--eval-every", "50",
            "--eval-episodes", "1", "--eval-max-steps", "30", "--threads", "1", *sets]  # fmt: skip
    assert main(argv) == 0
    results = load_results(tmp_path)
    assert sorted(r["algo"] for r in results) == ["gcg-speed", "gcg-uncertain"]
    for r in results:
        assert r["hyperparams"]["ensemble_size"] == 2
        speeds = [p["train_mean_speed"] for p in r["curve"]]
        assert all(0.5 <= v <= 4.0 for v in speeds) and len(set(speeds)) == 2
    from gcg_agent import GCG

    path = result_path(tmp_path, "GCGHallway-v0-speed", "gcg-uncertain", 0).with_suffix(".zip")
    model = GCG.load(path)
    assert model.risk_lambda == 1.0 and model.policy.objective.speed_cost.speed_range == (0.5, 4.0)


def test_corrupt_or_partial_result_is_reported_not_used(tmp_path, capsys):
    path = result_path(tmp_path, "GCGHallwayDiscrete-v0", "gcg", 0)
    path.parent.mkdir(parents=True)
    path.write_text('{"schema": "gcg-bench/1", "status": "complete", "algo": "gcg", "cur')
    with pytest.raises(SystemExit) as error:
        main(["report", str(tmp_path)])
    assert error.value.code == 2
    assert str(path) in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _run(tmp_path, "--algos", "gcg", "--seeds", "0", "--steps", "60")
    assert "cannot be read as JSON" in capsys.readouterr().err
    path.write_text(json.dumps({"schema": "gcg-bench/1", "status": "complete"}))
    with pytest.raises(CorruptResultError, match="missing field"):
        load_results(tmp_path)


def test_unsupported_pairs_and_bad_settings_fail_before_any_run(tmp_path, capsys):
    gcg_message = "learning_starts = 'abc' is not allowed: must be an integer >= 0"  # GCG's own
    for argv, message in [
        (["--algos", "dqn", "--envs", "GCGHallway-v0"], "dqn cannot run on GCGHallway-v0"),
        (["--algos", "td3"], "algorithm 'td3' is not known"),
        (["--algos", "gcg", "--set", "gcg.num_sampels=3"], "['num_sampels'] not accepted"),
        (["--algos", "gcg", "--set", "ppo.n_steps=3"], "ppo is not among the selected"),
        (["--algos", "gcg", "--set", "gcg.learning_starts=abc"],
         f"gcg on GCGHallwayDiscrete-v0: {gcg_message}"),
        (["--algos", "gcg,dqn", "--set", "dqn.learning_starts=abc"],
         "dqn on GCGHallwayDiscrete-v0: learning_starts = 'abc' is not allowed: must be an "
         "integer"),  # SB3 would take it and fail in learn()
        (["--algos", "ppo", "--set", "ppo.clip_range=wide"],
         "ppo on GCGHallwayDiscrete-v0: clip_range = 'wide' is not allowed: must be a number"),
        (["--algos", "gcg", "--set", "gcg.planner=mppi"],
         "gcg on GCGHallwayDiscrete-v0: planner = 'mppi' is not known"),  # checked at setup
        (["--algos", "ppo", "--set", "ppo.batch_size=1"],
         "ppo on GCGHallwayDiscrete-v0: AssertionError: `batch_size` must be greater than 1"),
    ]:  # fmt: skip
        begin = time.perf_counter()
        with pytest.raises(SystemExit) as error:
            main(["run", "--out", str(tmp_path), *argv])
        assert error.value.code == 2
        err = capsys.readouterr().err
        assert err.startswith("gcg-bench run: error: ") and err.count("\n") == 1, err
        assert message in err
        assert time.perf_counter() - begin < 30  # no pool: it used to start one, and fail there
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("argv", "seeds"),
    [
        ([], [0, 1, 2]),
        (["--seeds", "100"], [100]),
        (["--seeds", "0"], [0]),
        (["--seeds", "10-14"], [10, 11, 12, 13, 14]),
        (["--seeds", "3,7"], [3, 7]),
        (["--seeds", "1,5-7"], [1, 5, 6, 7]),
        (["--seeds", "13,"], [13]),  # as commands recorded before --seeds took a count
        (["--n-seeds", "5"], [0, 1, 2, 3, 4]),
    ],
)
def test_seeds_are_seeds_and_a_count_has_its_own_flag(argv, seeds):
    assert _seed_list(_parser().parse_args(["run", *argv])) == seeds


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("-3", "'-3' is not allowed: give seeds >= 0 as N, A-B (A <= B) or a list of those"),
        ("1,1", "'1,1' is not allowed: names seed(s) [1] more than once"),
        ("3,1-4", "'3,1-4' is not allowed: names seed(s) [3] more than once"),
        ("", "'' is not allowed: give seeds >= 0"),
        (",", "',' is not allowed: give seeds >= 0"),
        ("5-3", "'5-3' is not allowed: the range 5-3 is empty (A-B needs A <= B)"),
        ("abc", "'abc' is not allowed: give seeds >= 0"),
        ("1.5", "'1.5' is not allowed: give seeds >= 0"),
    ],
)
def test_bad_seeds_are_refused_in_one_line(text, message, capsys):
    with pytest.raises(SystemExit) as error:
        _parser().parse_args(["run", f"--seeds={text}"])
    assert error.value.code == 2
    last = capsys.readouterr().err.splitlines()[-1]
    assert last.startswith(f"gcg-bench run: error: argument --seeds: {message}"), last


def test_seeds_and_n_seeds_exclude_each_other(capsys):
    with pytest.raises(SystemExit):
        _parser().parse_args(["run", "--seeds", "1", "--n-seeds", "2"])
    assert "not allowed with argument" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _parser().parse_args(["run", "--n-seeds", "0"])
    assert "argument --n-seeds: 0 is not allowed: must be >= 1" in capsys.readouterr().err


def test_the_plan_names_the_seeds_as_seeds_takes_them():
    assert _seed_text([10, 11, 12, 13, 14]) == "10-14"
    assert _seed_text([1, 5, 6, 7]) == "1,5-7"
    assert _seed_text([0, 1]) == "0,1"
    assert _seed_text([3]) == "3"
    assert _seeds_roundtrip([2, 3, 4, 9, 20, 21])


def _seeds_roundtrip(seeds: list[int]) -> bool:
    from gcg_bench.cli import _seeds

    return _seeds(_seed_text(seeds)) == seeds


def test_ray_backend_gives_the_same_results_as_the_pool(tmp_path):
    pytest.importorskip("ray")
    args = ["--algos", "gcg", "--seeds", "1,2", "--steps", "60", "--eval-every", "30"]
    assert _run(tmp_path / "local", *args, "--workers", "2") == 0
    assert _run(tmp_path / "ray", *args, "--workers", "2", "--backend", "ray") == 0
    local, remote = load_results(tmp_path / "local"), load_results(tmp_path / "ray")
    assert len(local) == len(remote) == 2
    for a, b in zip(local, remote, strict=True):
        assert a["seed"] == b["seed"]
        assert [p["distances"] for p in a["curve"]] == [p["distances"] for p in b["curve"]]
        assert a["collision_steps"] == b["collision_steps"]
    assert local[0]["collision_steps"] != local[1]["collision_steps"]  # seeds differ
