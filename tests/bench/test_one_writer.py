"""One writer per run: gcg-bench's workers end with it (also by SIGKILL), a run held by a live
process is refused, and a hold left by a dead one is taken over."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcg_bench.cli import main
from gcg_bench.results import hold_run, holder_of, load_results, lock_path, result_path
from gcg_bench.runner import RunTask, run_task

ENV = "GCGHallwayDiscrete-v0"
# GCG plans with 8 samples and learns after 50 steps; every 50 steps it evaluates one short
# episode and checkpoints.
ARGS = [
    "--envs", ENV, "--algos", "gcg", "--seeds", "0", "--steps", "150", "--eval-every", "50",
    "--eval-episodes", "1", "--eval-max-steps", "30", "--threads", "1", "--workers", "1",
    "--set", "gcg.num_samples=8", "--set", "gcg.learning_starts=50",
    "--set", "gcg.buffer_size=1000",
]  # fmt: skip

linux_only = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")


def _group(pgid: int) -> dict[int, str]:
    """The live (not zombie) processes of process group ``pgid``: pid -> command line."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:  # ended meanwhile
            continue
        state, _ppid, group = stat.rsplit(")", 1)[1].split()[:3]
        if int(group) == pgid and state != "Z":
            found[int(entry.name)] = cmdline
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@linux_only
def test_sigkill_of_gcg_bench_ends_its_workers_and_the_rerun_completes_the_run_alone(tmp_path):
    lock = lock_path(tmp_path, ENV, "gcg", 0)
    state = result_path(tmp_path, ENV, "gcg", 0).with_suffix(".ckpt") / "state.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcg_bench", "run", "--out", str(tmp_path), *ARGS],
        start_new_session=True,  # its own process group: every process it starts is in it
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "SDL_VIDEODRIVER": "dummy"},
    )
    try:
        deadline = time.monotonic() + 120
        while not state.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert state.exists(), "no checkpoint appeared"
        worker = json.loads(lock.read_text())["pid"]  # the lock names the run's one writer
        started = _group(proc.pid)
        assert worker in started and worker != proc.pid
        os.kill(proc.pid, signal.SIGKILL)  # gcg-bench alone, not its group
        proc.wait()
        deadline = time.monotonic() + 10
        while _group(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(worker), "the worker outlived gcg-bench"
        assert _group(proc.pid) == {}, f"outlived gcg-bench: {_group(proc.pid)}"
    finally:
        if proc.poll() is None or _group(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = json.loads(state.read_text())
    assert before["num_timesteps"] in (50, 100)  # a checkpoint before the end
    path = result_path(tmp_path, ENV, "gcg", 0)
    assert not path.exists()
    assert lock.exists() and holder_of(lock) is None  # the dead worker's hold: stale
    assert main(["run", "--out", str(tmp_path), *ARGS]) == 0  # takes it over
    (result,) = load_results(tmp_path)
    assert result["resumed"] is True
    assert [p["env_steps"] for p in result["curve"]] == [50, 100, 150]
    kept = len(before["curve"])
    assert result["curve"][:kept] == before["curve"]  # the points before the kill are kept
    assert result["collision_steps"][: len(before["collision_steps"])] == before["collision_steps"]
    assert not state.parent.exists() and not lock.exists()  # removed once the result is written
    written = path.stat().st_mtime_ns
    time.sleep(1.0)
    assert path.stat().st_mtime_ns == written  # nobody else writes it


def test_a_run_held_by_a_live_process_is_refused_naming_it(tmp_path, capsys):
    lock = lock_path(tmp_path, ENV, "gcg", 0)
    with hold_run(lock):
        holder = json.loads(lock.read_text())
        assert holder["pid"] == os.getpid() and holder["host"]
        with pytest.raises(SystemExit) as error:
            main(["run", "--out", str(tmp_path), *ARGS])
        assert error.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("gcg-bench run: error: ")
        assert f"GCGHallwayDiscrete-v0/gcg/seed_0 is being trained by pid {os.getpid()}" in err
        assert "nothing was run" in err
        # A run that another process took between that check and the worker: left to it.
        task = RunTask(algo="gcg", env=ENV, seed=0, steps=100, out=str(tmp_path), hyperparams={})
        outcome = run_task(task)
        assert outcome["status"] == "held" and f"pid {os.getpid()}" in outcome["error"]
        with pytest.raises(RuntimeError, match="is being trained by"), hold_run(lock):
            pass
    assert not lock.exists()
    assert not result_path(tmp_path, ENV, "gcg", 0).exists()


def test_a_hold_left_by_a_dead_process_is_taken_over(tmp_path):
    lock = lock_path(tmp_path, ENV, "gcg", 0)
    lock.parent.mkdir(parents=True)
    lock.write_text(json.dumps({"pid": 999_999_999, "host": "gone", "since": "then"}))  # no flock
    assert holder_of(lock) is None and not lock.exists()  # the check removes it
    lock.write_text("")
    with hold_run(lock):
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    assert not lock.exists()
