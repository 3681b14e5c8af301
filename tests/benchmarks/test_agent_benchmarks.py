"""The agent benchmarks run end to end on tiny budgets (their numbers are not checked here)."""

from __future__ import annotations

import json

import pytest

from benchmarks import ensemble_latency, planner_latency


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
    assert saved["num_samples"] == 64
    assert saved["planning_dtype"] == "float32" and saved["matmul_peak_bf16_gflops"] is None
    assert "| 64 | 4 | float32 |" in capsys.readouterr().out


def test_planner_latency_in_bfloat16_compares_with_the_bfloat16_peak(capsys):
    args = ["--num-samples", "32", "--horizon", "2", "--repeats", "1", "--threads", "1"]
    result = planner_latency.main([*args, "--planning-dtype", "bfloat16"])
    assert result["planning_dtype"] == "bfloat16" and result["matmul_peak_bf16_gflops"] > 0
    ratio = result["fraction_of_fp32_peak"] / result["fraction_of_peak"]
    assert ratio == pytest.approx(result["matmul_peak_bf16_gflops"] / result["matmul_peak_gflops"])
    assert "| 32 | 2 | bfloat16 |" in capsys.readouterr().out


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


@pytest.mark.parametrize("module", [planner_latency, ensemble_latency])
def test_latency_benchmarks_reject_a_count_below_one(module, capsys):
    with pytest.raises(SystemExit):
        module.main(["--repeats", "0"])
    assert "--repeats must be a positive integer, got 0" in capsys.readouterr().err
