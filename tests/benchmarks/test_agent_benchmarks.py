"""The agent benchmarks run end to end on tiny budgets (their numbers are not checked here)."""

from __future__ import annotations

import json

import pytest
import torch as th

from benchmarks import ensemble_latency, learn_gcg, planner_latency, rollout_paths
from gcg_agent import GCG
from gcg_agent.policies import GCGModel


def test_planner_latency_reports_ms_flops_and_peak(tmp_path, capsys):
    out = tmp_path / "latency.json"
    result = planner_latency.main(
        [
            "--num-samples",
            "64",
            "--horizon",
            "4",
            "--repeats",
            "2",
            "--threads",
            "1",
            "--json",
            str(out),
        ]
    )
    assert result["plan_ms_median"] > 0 and result["matmul_peak_gflops"] > 0
    assert 0 < result["fraction_of_peak"] < 1.5
    # 64 sequences x 4 steps x 2 x (action net 16 + 256 + LSTM 80 x 256 + head 64 x 32 + 32)
    expected = 2 * 64 * 4 * (16 + 256 + 80 * 256 + 64 * 32 + 32) / 1e9
    assert result["plan_gflop"] > expected  # plus the encoder
    saved = json.loads(out.read_text())
    assert saved["num_samples"] == 64 and saved["fused_rows"] == 512
    assert saved["planning_dtype"] == "float32" and saved["matmul_peak_bf16_gflops"] is None
    assert "| 64 | 4 | float32 |" in capsys.readouterr().out


def test_planner_latency_in_bfloat16_compares_with_the_bfloat16_peak(capsys):
    args = ["--num-samples", "32", "--horizon", "2", "--repeats", "1", "--threads", "1"]
    result = planner_latency.main([*args, "--planning-dtype", "bfloat16"])
    assert result["planning_dtype"] == "bfloat16" and result["matmul_peak_bf16_gflops"] > 0
    ratio = result["fraction_of_fp32_peak"] / result["fraction_of_peak"]
    assert ratio == pytest.approx(result["matmul_peak_bf16_gflops"] / result["matmul_peak_gflops"])
    assert "| 32 | 2 | bfloat16 |" in capsys.readouterr().out


def test_planner_latency_can_time_the_chunked_loop_and_rejects_negative_rows(capsys):
    args = ["--num-samples", "32", "--horizon", "2", "--repeats", "1", "--threads", "1"]
    assert planner_latency.main([*args, "--fused-rows", "0"])["fused_rows"] == 0
    with pytest.raises(SystemExit):
        planner_latency.main([*args, "--fused-rows", "-1"])
    assert "--fused-rows must be 0 or more, got -1" in capsys.readouterr().err


def test_planner_latency_times_a_smaller_lstm_and_counts_its_flops(capsys):
    """--rnn-units 32: the model's LSTM has 32 units, and the plan's FLOP count shrinks by the
    gate products' difference, (16 + 64) x 256 - (16 + 32) x 128 per sequence step, the head's
    first layer's, (64 - 32) x 32, and, once per plan, the initial state's, 128 x (128 - 64)."""
    args = ["--num-samples", "32", "--horizon", "2", "--repeats", "1", "--threads", "1"]
    small, full = (planner_latency.main([*args, *extra]) for extra in (["--rnn-units", "32"], []))
    assert small["rnn_units"] == 32 and full["rnn_units"] == 64
    per_step = (16 + 64) * 256 - (16 + 32) * 128 + (64 - 32) * 32
    expected = 2 * (per_step * 32 * 2 + 128 * (128 - 64))
    assert (full["plan_gflop"] - small["plan_gflop"]) * 1e9 == pytest.approx(expected)
    with pytest.raises(SystemExit):
        planner_latency.main([*args, "--rnn-units", "0"])
    assert "--rnn-units must be a positive integer, got 0" in capsys.readouterr().err


def test_rollout_paths_times_each_path_per_k(tmp_path, capsys, monkeypatch):
    kernel_calls = []
    unpatched = GCGModel._lstm_outputs

    def counted(self, *args):
        kernel_calls.append(args[2].shape[0])
        return unpatched(self, *args)

    monkeypatch.setattr(GCGModel, "_lstm_outputs", counted)
    out = tmp_path / "paths.json"
    result = rollout_paths.main(
        f"--num-samples 16 40 --horizon 4 --repeats 2 --threads 1 --json {out}".split()
    )
    assert [row["num_samples"] for row in result["rows"]] == [16, 40]
    for row in result["rows"]:
        assert len(row["runs_ms"]["loop"]) == len(row["runs_ms"]["fused"]) == 2
    # Only the fused-kernel plans (2 warm-up + 2 timed per K) call nn.LSTM.
    assert kernel_calls == [16] * 4 + [40] * 4
    assert json.loads(out.read_text())["repeats"] == 2
    assert "| 40 |" in capsys.readouterr().out


def test_ensemble_latency_times_both_models_in_one_run(tmp_path, capsys):
    out = tmp_path / "ensemble.json"
    result = ensemble_latency.main(
        "--num-samples 32 --horizon 4 --members 2 --mc-samples 3 --repeats 2 --threads 1 "
        f"--json {out}".split()
    )
    assert result["single_ms_median"] > 0 and result["ensemble_ms_median"] > 0
    assert result["ratio_per_member"] == result["ratio"] / 2
    assert json.loads(out.read_text())["members"] == 2
    assert "| 32 | 4 | 2 | 3 |" in capsys.readouterr().out


def test_learn_gcg_writes_results_and_a_curve(tmp_path):
    learn_gcg.main(
        [
            "--seeds",
            "0",
            "--steps",
            "120",
            "--eval-every",
            "60",
            "--eval-episodes",
            "1",
            "--num-samples",
            "8",
            "--learning-starts",
            "40",
            "--out",
            str(tmp_path),
        ]
    )
    result = json.loads((tmp_path / "seed_0.json").read_text())
    assert [p["env_steps"] for p in result["curve"]] == [60, 120]
    assert all(p["mean_distance"] > 0 for p in result["curve"])
    assert (tmp_path / "learning_curve.png").stat().st_size > 1000


def test_eval_planners_scores_one_model_with_each_planner(tmp_path, capsys):
    from benchmarks import eval_planners
    from gcg_agent import GCG

    model = GCG("CnnPolicy", "GCGHallway-v0", num_samples=8, learning_starts=10, seed=0)
    model.learn(30)
    model.save(tmp_path / "m")
    rows = eval_planners.main(
        [str(tmp_path / "m.zip"), "--variants", "random_shooting:4", "hold:2", "cem:8",
         "hold:2@bfloat16", "--episodes", "1", "--json", str(tmp_path / "rows.json")]
    )  # fmt: skip
    assert [r["variant"] for r in rows] == [
        "random_shooting:4",
        "hold:2",
        "cem:8",
        "hold:2@bfloat16",
    ]
    assert all(r["mean_distance"] > 0 for r in rows)
    assert json.loads((tmp_path / "rows.json").read_text())["rows"][1]["variant"] == "hold:2"
    with pytest.raises(ValueError, match="planning_dtype = 'fp8' is not known"):
        eval_planners.main([str(tmp_path / "m.zip"), "--variants", "hold:2@fp8", "--episodes", "1"])
    with pytest.raises(SystemExit):  # before loading the model
        eval_planners.main([str(tmp_path / "missing.zip"), "--episodes", "0"])
    assert "--episodes must be a positive integer, got 0" in capsys.readouterr().err


def test_planning_precision_compares_the_picks_of_both_precisions(tmp_path, capsys):
    from benchmarks import planning_precision
    from gcg_agent import GCG

    model = GCG("CnnPolicy", "GCGHallway-v0", num_samples=8, learning_starts=10, seed=0)
    model.learn(30)
    model.save(tmp_path / "m")
    result = planning_precision.main(
        [str(tmp_path / "m.zip"), "--num-samples", "600", "--hold", "2", "--steps", "3",
         "--json", str(tmp_path / "p.json")]
    )  # fmt: skip
    assert result["steps"] == 3 and 0 <= result["same_pick"] <= 1
    assert 0 <= result["regret_mean"] <= result["regret_max"]
    assert len(json.loads((tmp_path / "p.json").read_text())["rows"]) == 3
    assert "| 600 | 2 | 3 |" in capsys.readouterr().out


def test_planner_of_parses_each_variant_and_names_a_bad_one():
    from benchmarks.eval_planners import planner_of
    from gcg_agent import GCG

    model = GCG("CnnPolicy", "GCGHallway-v0", num_samples=8, seed=0)
    assert (planner_of("hold:4", model).num_samples, planner_of("hold:4", model).hold) == (8, 4)
    held = planner_of("hold:4:512", model)
    assert (held.num_samples, held.hold) == (512, 4)
    assert planner_of("random_shooting:64", model).num_samples == 64
    for bad in ("hold:4:", "hold:x", "random_shooting:4:8", "cem"):
        with pytest.raises(ValueError, match=f"variant '{bad}': expected name:integer"):
            planner_of(bad, model)
    with pytest.raises(ValueError, match="name must be random_shooting, hold or cem"):
        planner_of("mppi:8", model)


def test_learn_gcg_evaluates_with_the_eval_planner_and_trains_with_its_own(monkeypatch, tmp_path):
    from gcg_agent import GCG
    from gcg_agent.planners import make_planner

    model = GCG("CnnPolicy", "GCGHallway-v0", num_samples=8, learning_starts=10, seed=0)
    planner = make_planner("random_shooting", model.action_space, model.horizon, 8, hold=4)
    callback = learn_gcg.DistanceEval("GCGHallway-v0", 20, 2, 0, planner)
    seen = []

    def spy(envs, policy, seed):
        seen.append((len(envs), model.policy.planner.hold))
        return [1.0] * len(envs)

    monkeypatch.setattr(learn_gcg, "evaluate_distance_batched", spy)
    model.learn(40, callback=callback)
    assert seen == [(2, 4), (2, 4)] and model.policy.planner.hold == 1
    assert [p["mean_distance"] for p in callback.curve] == [1.0, 1.0]
    with pytest.raises(ValueError, match="--eval-hold needs --planner random_shooting"):
        learn_gcg.main(["--planner", "cem", "--eval-hold", "2", "--out", str(tmp_path)])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--steps", "0"], "--steps must be a positive integer, got 0"),
        (["--eval-every", "-5"], "--eval-every must be a positive integer, got -5"),
        (["--eval-episodes", "0"], "--eval-episodes must be a positive integer, got 0"),
        (["--threads", "0"], "--threads must be a positive integer, got 0"),
        (
            ["--steps", "1000", "--eval-every", "300"],
            "--steps 1000 must be a multiple of --eval-every 300",
        ),
        (["--augment-mirror", "1"], "--augment-mirror: augment_mirror = [1] is not allowed"),
        (["--collision-fraction", "1.5"], "--collision-fraction must be in [0, 1], got 1.5"),
        (["--weight-decay", "-0.1"], "--weight-decay must be a finite number >= 0, got -0.1"),
        (["--weight-decay", "inf"], "--weight-decay must be a finite number >= 0, got inf"),
        (["--mc-samples", "0"], "--mc-samples must be a positive integer, got 0"),
        (["--ensemble-size", "0"], "--ensemble-size must be a positive integer, got 0"),
        (["--horizon", "0"], "--horizon must be a positive integer, got 0"),
        (["--horizon", "4", "--hold", "5"], "--hold must be in [1, --horizon 4], got 5"),
        (["--eval-hold", "0"], "--eval-hold must be in [1, --horizon 16], got 0"),
        (["--rnn-units", "0"], "--rnn-units must be a positive integer, got 0"),
        (["--random-hold", "0"], "--random-hold must be a positive integer, got 0"),
        (["--learning-starts", "-1"], "--learning-starts must be >= 0, got -1"),
        (["--random-steps", "-5"], "--random-steps must be >= 0, got -5"),
        (["--explore-with-average"], "--explore-with-average needs --average-tau above 0, got 0.0"),
        (["--exploration-schedule", "0:0.25", "5000"], "'5000' is not STEP:VALUE"),
        (
            ["--exploration-schedule=-5:0.1"],
            "--exploration-schedule: schedule point (-5, 0.1) is not allowed: env steps must be",
        ),
        (["--exploration-schedule", "0:-0.1"], "value -0.1 at env step 0 is not allowed"),
        (["--exploration-schedule", "0:0.2", "0:0.1"], "with strictly increasing env steps"),
        (
            ["--env", "GCGHallwayDiscrete-v0", "--exploration-schedule", "0:1.5"],
            "--exploration-schedule: exploration_schedule value 1.5 at env step 0 is not allowed",
        ),
        (["--dropout", "1.0"], "dropout = 1.0 is not allowed: must be a number in [0, 1)"),
        (["--mc-samples", "4"], "mc_samples = 4 needs dropout > 0"),
        (["--risk-lambda", "-1", "--dropout", "0.1"], "risk_lambda = -1.0 is not allowed"),
    ],
)
def test_learn_gcg_rejects_bad_counts_before_training(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit):
        learn_gcg.main([*argv, "--out", str(tmp_path / "out")])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_average_ablation_evaluates_each_average_beside_the_online_weights(tmp_path):
    from benchmarks import average_ablation

    average_ablation.main(
        "--taus 1 0.01 --seeds 0 --steps 120 --eval-every 60 --eval-episodes 2 "
        f"--num-samples 8 --learning-starts 40 --out {tmp_path}".split()
    )
    result = json.loads((tmp_path / "seed_0.json").read_text())
    assert result["taus"] == [1.0, 0.01]
    rows = result["averages"]
    assert [r["env_steps"] for r in rows] == [60, 120]
    # tau = 1: the average is the online weights, so it drives exactly the online curve
    assert [r["average_1"] for r in rows] == [p["mean_distance"] for p in result["curve"]]
    assert [r["distances_1"] for r in rows] == [p["distances"] for p in result["curve"]]
    assert all(len(r["distances_0.01"]) == 2 for r in rows)
    with pytest.raises(ValueError, match=r"taus \[0.0\] are not allowed"):
        average_ablation.AveragedDistanceEval("GCGHallway-v0", 60, 1, 0, taus=(0.0,))
    with pytest.raises(ValueError, match="run it without --average-tau"):
        average_ablation.main(
            f"--average-tau 0.1 --seeds 0 --steps 10 --eval-every 10 --out {tmp_path}".split()
        )


def test_planner_probes_select_score_and_run(tmp_path):
    from gymnasium import spaces

    from benchmarks import planner_probes
    from gcg_agent import GCG

    box = spaces.Box(-1.0, 1.0, (1,))
    gen = th.Generator().manual_seed(0)

    def spiky(c):  # a narrow spike of 1 at 0.5, a broad bump of 0.8 at -0.5
        x = c[..., 0]
        spike = (1 - (x - 0.5).abs() / 0.1).clamp_min(0)
        return (spike + 0.8 * (1 - (x + 0.5).abs() / 0.5).clamp_min(0)).mean(dim=-1)

    cpu = th.device("cpu")
    plain, _ = planner_probes.ProbePlanner(box, 4, 256, 4, sobol=True).plan(spiky, 1, gen, cpu)
    robust = planner_probes.ProbePlanner(box, 4, 256, 4, sobol=True, robust=0.3)
    best, _ = robust.plan(spiky, 1, gen, cpu)
    assert abs(plain[0, 0, 0] - 0.5) < 0.02  # Sobol covers [-1, 1] densely: on the spike
    assert abs(best[0, 0, 0] + 0.5) < 0.02  # worst-of-three prefers the broad bump
    top, _ = planner_probes.ProbePlanner(box, 4, 64, 4, topk=64).plan(spiky, 1, gen, cpu)
    assert top.abs().max() < 0.3  # the mean of all 64 uniform sequences
    segmented = planner_probes.ProbePlanner(box, 8, 32, 1, segments=(1, 3, 4))
    best, _ = segmented.plan(lambda c: c[..., 0].sum(dim=-1), 1, gen, cpu)
    assert best.shape == (1, 8, 1) and best.sum() > 0  # the highest-scoring of 32 draws
    assert len(best[0, 1:4].unique()) == 1 and len(best[0, 4:].unique()) == 1
    with pytest.raises(ValueError, match=r"seg=\(2, 2\): positive lengths summing to H = 8"):
        planner_probes.ProbePlanner(box, 8, 32, 1, segments=(2, 2))
    mixed = planner_probes.ProbePlanner(box, 8, 7, 1, holds=(2, 4))
    seen = []
    mixed.plan(lambda c: seen.append(c) or c[..., 0].sum(dim=-1), 1, gen, cpu)
    held2, held4 = seen[0][0, :4, :, 0], seen[0][0, 4:, :, 0]  # 4 + 3 of the 7 candidates
    assert (held2[:, ::2] == held2[:, 1::2]).all() and (held2[:, 0] != held2[:, 2]).all()
    assert (held4 == held4[:, [0, 0, 0, 0, 4, 4, 4, 4]]).all()
    assert (held4[:, 0] != held4[:, 4]).all()
    with pytest.raises(ValueError, match=r"holds=\(0, 4\): 1 to K = 7 holds of at least 1"):
        planner_probes.ProbePlanner(box, 8, 7, 1, holds=(0, 4))
    with pytest.raises(ValueError, match=r"seg=\(4, 4\), holds=\(2, 4\): each sets the whole"):
        planner_probes.ProbePlanner(box, 8, 7, 1, segments=(4, 4), holds=(2, 4))
    model = GCG("CnnPolicy", "GCGHallway-v0", num_samples=8, learning_starts=10, seed=0)
    model.learn(30)
    model.save(tmp_path / "m")
    policy, obs = model.policy, th.zeros((1, 4, 36, 64), dtype=th.uint8)
    state, seqs = policy.encode(obs), th.rand((1, 5, 16, 1)) * 2 - 1
    first = planner_probes.objective_score(model, "first8")(state, seqs)
    th.testing.assert_close(first, policy.score_sequences(state, seqs[:, :, :8]))
    assert planner_probes.objective_score(model, "disc1.0")(state, seqs).shape == (1, 5)
    with pytest.raises(ValueError, match="obj='max': must be firstP, discG or last"):
        planner_probes.objective_score(model, "max")
    zero = planner_probes.with_action_costs(lambda *args: th.zeros((1, 2)), 0.5, 2.0)
    steps = th.tensor([[[0.5], [0.5], [0.5]], [[-1.0], [1.0], [-1.0]]])[None]  # (1, 2, 3, 1)
    th.testing.assert_close(zero(None, steps), th.tensor([[-0.25, -0.5 - 4.0]]))
    planner_probes.configurer(model)("steer=0.1,smooth=0.2")
    cost = 0.1 * seqs.abs().mean(dim=(-2, -1)) + 0.2 * seqs.diff(dim=-2).abs().mean(dim=(-2, -1))
    plain = type(policy).score_sequences(policy, state, seqs)
    th.testing.assert_close(policy.score_sequences(state, seqs), plain - cost)
    planner_probes.configurer(model)("base")
    th.testing.assert_close(policy.score_sequences(state, seqs), plain)
    with pytest.raises(ValueError, match="seg='4-x': expected step counts joined by '-'"):
        planner_probes.configurer(model)("seg=4-x")
    with pytest.raises(ValueError, match=r"unknown keys \['kk'\]"):
        planner_probes.configurer(model)("kk=3")
    rows = planner_probes.main(
        [str(tmp_path / "m.zip"), "--variants", "base", "obj=first4,k=16", "robust=0.2,k=16",
         "seg=4-4-8,k=16,steer=0.1", "holds=2-4,k=16", "--episodes", "1"]
    )  # fmt: skip
    assert [r["variant"] for r in rows] == [
        "base", "obj=first4,k=16", "robust=0.2,k=16", "seg=4-4-8,k=16,steer=0.1", "holds=2-4,k=16"
    ]  # fmt: skip
    assert all(r["mean_distance"] > 0 for r in rows)


@pytest.mark.parametrize("module", [planner_latency, ensemble_latency, rollout_paths])
def test_latency_benchmarks_reject_a_count_below_one(module, capsys):
    with pytest.raises(SystemExit):
        module.main(["--repeats", "0"])
    assert "--repeats must be a positive integer, got 0" in capsys.readouterr().err


def test_learn_gcg_trains_and_plans_with_mc_dropout(tmp_path):
    learn_gcg.main(
        "--seeds 0 --steps 60 --eval-every 60 --eval-episodes 1 --num-samples 8 "
        "--learning-starts 40 --dropout 0.2 --mc-samples 3 --risk-lambda 1.5 --save "
        f"--out {tmp_path}".split()
    )
    model = GCG.load(tmp_path / "model_seed_0", device="cpu")
    assert (model.dropout, model.mc_samples, model.risk_lambda) == (0.2, 3, 1.5)
    assert model.policy.uses_estimates and model.policy.dropout_scales(True).shape[2] == 3
    settings = json.loads((tmp_path / "seed_0.json").read_text())["settings"]
    assert (settings["dropout"], settings["mc_samples"], settings["risk_lambda"]) == (0.2, 3, 1.5)


def test_learn_gcg_trains_with_adamw_and_its_weight_decay(tmp_path):
    learn_gcg.main(
        "--seeds 0 --steps 60 --eval-every 60 --eval-episodes 1 --num-samples 8 "
        f"--learning-starts 40 --weight-decay 0.05 --save --out {tmp_path}".split()
    )
    optimizer = GCG.load(tmp_path / "model_seed_0", device="cpu").policy.optimizer
    assert type(optimizer) is th.optim.AdamW and optimizer.defaults["weight_decay"] == 0.05
    assert json.loads((tmp_path / "seed_0.json").read_text())["settings"]["weight_decay"] == 0.05


def test_learn_gcg_holds_the_random_actions_before_learning_starts(tmp_path):
    learn_gcg.main(
        "--seeds 0 --steps 60 --eval-every 60 --eval-episodes 1 --num-samples 8 "
        f"--learning-starts 40 --random-hold 4 --save --out {tmp_path}".split()
    )
    model = GCG.load(tmp_path / "model_seed_0", device="cpu")
    assert model.random_hold == 4
    assert json.loads((tmp_path / "seed_0.json").read_text())["settings"]["random_hold"] == 4


def test_learn_gcg_trains_and_plans_with_a_bootstrap_ensemble_and_its_average(tmp_path):
    learn_gcg.main(
        "--seeds 0 --steps 60 --eval-every 60 --eval-episodes 1 --num-samples 8 "
        f"--learning-starts 40 --ensemble-size 2 --average-tau 0.01 --save --out {tmp_path}".split()
    )
    policy = GCG.load(tmp_path / "model_seed_0", device="cpu").policy
    assert len(policy.model) == len(policy.model_average) == 2 and policy.uses_estimates
    online, average = policy.model.state_dict(), policy.model_average.state_dict()
    assert any(not th.equal(online[name], average[name]) for name in online)
    assert json.loads((tmp_path / "seed_0.json").read_text())["settings"]["ensemble_size"] == 2


def test_learn_gcg_passes_the_exploration_schedule_and_the_lstm_size(tmp_path):
    learn_gcg.main(
        "--seeds 0 --steps 60 --eval-every 60 --eval-episodes 1 --num-samples 8 "
        "--learning-starts 40 --exploration-schedule 0:0.3 50:0.1 --rnn-units 24 "
        f"--save --out {tmp_path}".split()
    )
    model = GCG.load(tmp_path / "model_seed_0", device="cpu")
    assert model.exploration_schedule.points == [(0, 0.3), (50, 0.1)]
    assert model.exploration_rate == pytest.approx(0.1)  # the last step's, past 50
    assert model.policy.model.rnn.hidden_size == 24
    settings = json.loads((tmp_path / "seed_0.json").read_text())["settings"]
    assert settings["exploration_schedule"] == [[0, 0.3], [50, 0.1]]
    assert settings["rnn_units"] == 24


def test_learn_gcg_trains_with_the_given_convolution_strides(tmp_path):
    learn_gcg.main(
        "--seeds 0 --steps 60 --eval-every 60 --eval-episodes 1 --num-samples 8 "
        "--learning-starts 40 --conv-strides 3 2 1 --conv-kernels 6 4 3 "
        f"--save --out {tmp_path}".split()
    )
    encoder = GCG.load(tmp_path / "model_seed_0", device="cpu").policy.model.features_extractor
    assert encoder.grid == (2, 7)
    assert [m.stride for m in encoder.cnn if isinstance(m, th.nn.Conv2d)] == [
        (3, 3),
        (2, 2),
        (1, 1),
    ]
    settings = json.loads((tmp_path / "seed_0.json").read_text())["settings"]
    assert settings["conv_strides"] == [3, 2, 1] and settings["conv_kernels"] == [6, 4, 3]


def test_learn_gcg_plans_over_the_given_horizon(tmp_path):
    learn_gcg.main(
        "--seeds 0 --steps 60 --eval-every 60 --eval-episodes 1 --num-samples 8 "
        f"--learning-starts 40 --horizon 4 --hold 2 --save --out {tmp_path}".split()
    )
    model = GCG.load(tmp_path / "model_seed_0", device="cpu")
    assert model.horizon == 4 and model.policy.planner.horizon == 4
    assert model.replay_buffer.horizon == 4
    assert json.loads((tmp_path / "seed_0.json").read_text())["settings"]["horizon"] == 4


def test_oracle_planner_parses_variants_and_names_a_bad_one():
    from benchmarks.oracle_planner import DEFAULTS, parse_variant

    assert parse_variant("") == DEFAULTS
    assert parse_variant("k=4096,hold=1,margin=0.1") == {
        **DEFAULTS,
        "k": 4096,
        "hold": 1,
        "margin": 0.1,
    }
    for bad, message in [
        ("kk=3", "key in"),
        ("k", "must be key=value"),
        ("k=x", "k = 'x' is not a number"),
        ("k=0", "k must be a whole number >= 1"),
        ("hold=2.5", "hold must be a whole number"),
        ("hold=17", "hold must be <= h"),
        ("fresh=2", r"fresh must be 0 \(fixed candidates\) or 1"),
    ]:
        with pytest.raises(ValueError, match=message):
            parse_variant(bad)


def test_ranking_auc_counts_free_candidates_scored_above_colliding_ones():
    import numpy as np

    from benchmarks.oracle_planner import ranking_auc

    free = np.array([True, False, True, False])
    assert ranking_auc(np.array([4.0, 1.0, 3.0, 2.0]), free) == 1.0
    assert ranking_auc(np.array([1.0, 4.0, 2.0, 3.0]), free) == 0.0
    assert ranking_auc(np.array([4.0, 3.0, 1.0, 2.0]), free) == 0.5  # pairs: 2 of 4 right
    assert ranking_auc(np.array([1.0, 1.0, 1.0, 1.0]), free) == 0.5  # ties count half
    assert ranking_auc(np.array([1.0, 2.0]), np.array([True, True])) is None


def test_oracle_planner_drives_farther_than_random_and_diagnoses_a_model(tmp_path):
    import gymnasium as gym
    import numpy as np

    from benchmarks.oracle_planner import main, oracle_episode, parse_variant
    from gcg_envs.evaluation import evaluate_distance

    env = gym.make("GCGHallway-v0", config={"max_episode_steps": 40})
    oracle = [oracle_episode(env, seed, parse_variant("k=64")) for seed in range(3)]
    assert oracle == [20.0, 20.0, 20.0]  # a perfect model sees 8 m ahead: no crash in 20 m
    rng = np.random.default_rng(0)
    random = evaluate_distance(env, lambda obs: rng.uniform(-1, 1, (1,)).astype(np.float32), 3, 0)
    assert max(random) < 20.0

    model = GCG("CnnPolicy", "GCGHallway-v0", num_samples=8, learning_starts=10, seed=0)
    model.learn(30)
    model.save(tmp_path / "m")
    out = main(
        ["--model", str(tmp_path / "m.zip"), "--episodes", "2", "--json", str(tmp_path / "d.json")]
    )
    summary = out["summary"]
    assert summary["plans"] == sum(summary["chosen_first_histogram"]) > 0
    assert 0 <= summary["picked_colliding_with_free_available"] <= 1
    assert 0 <= summary["mean_free_fraction"] <= 1
    assert len(summary["before_crash"]) == summary["crashes"] <= 2
    assert json.loads((tmp_path / "d.json").read_text())["summary"]["plans"] == summary["plans"]
    rows = main(["--variants", "k=16,h=4,hold=1", "--episodes", "1", "--eval-seed", "5"])["rows"]
    assert rows[0]["settings"]["h"] == 4 and rows[0]["mean_distance"] > 0
