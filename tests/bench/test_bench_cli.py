"""gcg-bench end to end on tiny budgets: run, skip, resume after a kill, corrupt files, report."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from gcg_bench.cli import main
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
    args = ["--algos", "gcg,dqn", "--seeds", "2", "--steps", "120", "--eval-every", "60"]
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
    assert "4 complete (skipped), 0 to resume, 0 new" in capsys.readouterr().out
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
            "gcg-uncertain,gcg-speed", "--seeds", "1", "--steps", "100", "--eval-every", "50",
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


def test_resume_after_the_run_is_killed(tmp_path):
    args = ["--algos", "gcg", "--seeds", "1", "--steps", "400", "--eval-every", "100"]
    cmd = [sys.executable, "-m", "gcg_bench", "run", "--out", str(tmp_path), "--workers", "1"]
    cmd += ["--envs", "GCGHallwayDiscrete-v0", *TINY, *args]
    state = tmp_path / "GCGHallwayDiscrete-v0" / "gcg" / "seed_0.ckpt" / "state.json"
    proc = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 240
        while not state.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert state.exists(), "no checkpoint appeared"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its pool worker, mid-run
        proc.wait()
    before = json.loads(state.read_text())
    assert 100 <= before["num_timesteps"] < 400
    assert not result_path(tmp_path, "GCGHallwayDiscrete-v0", "gcg", 0).exists()
    assert _run(tmp_path, *args, "--workers", "1") == 0
    (result,) = load_results(tmp_path)
    assert result["resumed"] is True
    assert [p["env_steps"] for p in result["curve"]] == [100, 200, 300, 400]
    kept = len(before["curve"])
    assert result["curve"][:kept] == before["curve"]  # the points before the kill are kept
    assert result["collision_steps"][: len(before["collision_steps"])] == before["collision_steps"]
    assert not state.parent.exists()  # the checkpoint is removed once the result is written


def test_corrupt_or_partial_result_is_reported_not_used(tmp_path, capsys):
    path = result_path(tmp_path, "GCGHallwayDiscrete-v0", "gcg", 0)
    path.parent.mkdir(parents=True)
    path.write_text('{"schema": "gcg-bench/1", "status": "complete", "algo": "gcg", "cur')
    with pytest.raises(SystemExit) as error:
        main(["report", str(tmp_path)])
    assert error.value.code == 2
    assert str(path) in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _run(tmp_path, "--algos", "gcg", "--seeds", "1", "--steps", "60")
    assert "cannot be read as JSON" in capsys.readouterr().err
    path.write_text(json.dumps({"schema": "gcg-bench/1", "status": "complete"}))
    with pytest.raises(CorruptResultError, match="missing field"):
        load_results(tmp_path)


def test_unsupported_pairs_and_bad_settings_fail_before_any_run(tmp_path, capsys):
    for argv, message in [
        (["--algos", "dqn", "--envs", "GCGHallway-v0"], "dqn cannot run on GCGHallway-v0"),
        (["--algos", "sac"], "algorithm 'sac' is not known"),
        (["--algos", "gcg", "--set", "gcg.num_sampels=3"], "['num_sampels'] not accepted"),
        (["--algos", "gcg", "--set", "ppo.n_steps=3"], "ppo is not among the selected"),
    ]:
        with pytest.raises(SystemExit) as error:
            main(["run", "--out", str(tmp_path), *argv])
        assert error.value.code == 2
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "--out", str(tmp_path), "--seeds", "0"])
    assert "--seeds" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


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
