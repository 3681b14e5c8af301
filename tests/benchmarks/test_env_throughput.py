"""The throughput benchmark runs end to end (tiny budget; the numbers are not checked here)."""

from __future__ import annotations

import json

import pytest

from benchmarks import env_throughput


def test_quick_run_reports_every_env_and_ratio(tmp_path, capsys):
    out = tmp_path / "throughput.json"
    results = env_throughput.main(
        ["--steps", "300", "--peer-steps", "5", "--repeats", "1", "--json", str(out)]
    )
    printed = capsys.readouterr().out
    ids = [r.env_id for r in results]
    assert ids[:3] == ["GCGHallway-v0", "GCGHallwayDiscrete-v0", "GCGHallwayEmpty-v0"]
    assert "highway-fast-v0" in ids and "CarRacing-v3" in ids  # the dev extra installs both
    assert all(r.steps_per_s > 0 and r.rss_per_env_mb is not None for r in results)
    assert "| GCGHallway-v0 |" in printed and "GCGHallway-v0 / this" in printed
    assert json.loads(out.read_text())["results"][0]["env_id"] == "GCGHallway-v0"


def test_bad_arguments_are_rejected(capsys):
    with pytest.raises(SystemExit):
        env_throughput.main(["--steps", "0"])
    assert "--steps must be a positive integer, got 0" in capsys.readouterr().err
