"""Env throughput: steps per second through ``gym.make`` (default wrappers on) with random actions.

Measures every registered gcg-nav env id and, in the same run and process, the peers
highway-env ``highway-fast-v0`` and gymnasium ``CarRacing-v3`` when they are installed, and prints
the ratios (these machines are shared and noisy: compare within one run). Episodes end and reset as
they come, so reset cost is included. Also reports the resident memory one more env instance adds.

Usage::

    python -m benchmarks.env_throughput                 # full run (about 2 minutes)
    python -m benchmarks.env_throughput --steps 2000 --peer-steps 50 --repeats 1   # quick look
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import resource
import statistics
import sys
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym

import gcg_envs
from benchmarks.options import require_positive
from gcg_bench.results import atomic_write_json, machine

PEERS = ("highway-fast-v0", "CarRacing-v3")
REFERENCE = "GCGHallway-v0"


@dataclass
class Result:
    """Throughput of one env id: median steps/s over repeats, and the memory of one instance."""

    env_id: str
    steps_per_s: float
    runs: list[float]
    steps: int
    episodes: int
    rss_per_env_mb: float | None


def _rss_mb() -> float:
    """Resident set size of this process [MB] (Linux /proc; else the peak from getrusage)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def _make(env_id: str) -> gym.Env:
    if env_id == "highway-fast-v0":
        import highway_env  # noqa: F401  (registers highway-env's ids)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(env_id)


def available_peers() -> list[str]:
    """The peer ids whose packages are installed."""
    peers = []
    for env_id in PEERS:
        try:
            _make(env_id).close()
        except (ImportError, gym.error.Error) as error:
            print(f"skipping {env_id}: {error}", file=sys.stderr)
        else:
            peers.append(env_id)
    return peers


def time_steps(env: gym.Env, steps: int, seed: int) -> tuple[float, int]:
    """Steps/s over ``steps`` random actions (sampled before timing), and the episodes ended."""
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(min(steps, 4096))]
    env.reset(seed=seed)
    episodes = 0
    start = time.perf_counter()
    for t in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[t % len(actions)])
        if terminated or truncated:
            episodes += 1
            env.reset()
    return steps / (time.perf_counter() - start), episodes


def rss_per_instance(env_id: str, instances: int = 10) -> float:
    """Resident memory [MB] each additional instance adds, after a warm instance exists."""
    warm = _make(env_id)
    time_steps(warm, 10, seed=0)
    before = _rss_mb()
    envs = []
    for i in range(instances):
        env = _make(env_id)
        time_steps(env, 10, seed=i)
        envs.append(env)
    added = (_rss_mb() - before) / instances
    for env in [*envs, warm]:
        env.close()
    return added


def run(
    env_ids: list[str], steps: int, peer_steps: int, repeats: int, memory: bool = True
) -> list[Result]:
    """Time every env id ``repeats`` times, round-robin so that noise hits all alike."""
    envs = {env_id: _make(env_id) for env_id in env_ids}
    ours = {**gcg_envs.ENV_IDS, **gcg_envs.ENV_IDS_3D}
    budget = {env_id: steps if env_id in ours else peer_steps for env_id in env_ids}
    for env_id, env in envs.items():  # warm-up: imports, compiled kernels, caches
        time_steps(env, min(200, budget[env_id]), seed=0)
    runs: dict[str, list[float]] = {env_id: [] for env_id in env_ids}
    episodes = dict.fromkeys(env_ids, 0)
    for repeat in range(repeats):
        for env_id, env in envs.items():
            rate, ended = time_steps(env, budget[env_id], seed=repeat + 1)
            runs[env_id].append(rate)
            episodes[env_id] += ended
    for env in envs.values():
        env.close()
    return [
        Result(
            env_id,
            statistics.median(runs[env_id]),
            runs[env_id],
            budget[env_id] * repeats,
            episodes[env_id],
            rss_per_instance(env_id) if memory else None,
        )
        for env_id in env_ids
    ]


def ray_rates(seconds: float = 1.0) -> tuple[float, float]:
    """Rays/s of the batched caster vs one pymunk ``segment_query_first`` per ray from Python.

    Both cast the default 64-ray fan of GCGHallway-v0 from the car's camera at reset, on the
    same layout.
    """
    env = _make(REFERENCE)
    env.reset(seed=0)
    hallway = env.unwrapped
    origin, heading = hallway.camera_pose()
    caster, world = hallway._caster, hallway._world
    ends = [tuple(origin + d * caster.max_range) for d in caster.directions(heading)]

    def batched() -> None:
        caster.cast(origin, heading)

    def per_ray() -> None:
        for end in ends:
            world.space.segment_query_first(origin, end, 0.0, world.query_filter)

    rates = []
    for cast in (batched, per_ray):
        calls, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            cast()
            calls += 1
        rates.append(calls * len(ends) / (time.perf_counter() - start))
    env.close()
    return rates[0], rates[1]


def table(results: list[Result]) -> str:
    """Markdown table with the ratio of GCGHallway-v0 to each row."""
    reference = next((r.steps_per_s for r in results if r.env_id == REFERENCE), None)
    lines = [
        "| env id | steps/s (median) | runs | episodes | GCGHallway-v0 / this | "
        "RSS per extra instance [MB] |",
        "|---|---:|---|---:|---:|---:|",
    ]
    for r in results:
        ratio = f"{reference / r.steps_per_s:.1f}x" if reference else "-"
        rss = "-" if r.rss_per_env_mb is None else f"{r.rss_per_env_mb:.2f}"
        runs = ", ".join(f"{v:.0f}" for v in r.runs)
        lines.append(
            f"| {r.env_id} | {r.steps_per_s:,.0f} | {runs} | {r.episodes} | {ratio} | {rss} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[Result]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20_000, help="steps per repeat, our envs")
    parser.add_argument("--peer-steps", type=int, default=400, help="steps per repeat, peers")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-peers", action="store_true", help="only our env ids")
    parser.add_argument("--no-memory", action="store_true", help="skip the RSS measurement")
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args(argv)
    require_positive(parser, args, ("steps", "peer_steps", "repeats"))

    env_ids = [*gcg_envs.ENV_IDS, *gcg_envs.ENV_IDS_3D]
    env_ids += [] if args.no_peers else available_peers()
    results = run(env_ids, args.steps, args.peer_steps, args.repeats, memory=not args.no_memory)
    batched, per_ray = ray_rates()
    stamp = dt.date.today().isoformat()
    print(f"# env throughput, {stamp}, {machine()}")
    print(f"# command: python -m benchmarks.env_throughput {' '.join(argv or sys.argv[1:])}")
    print(table(results))
    print(
        f"\nray casting, 64-ray fan: batched {batched:,.0f} rays/s, one pymunk query per ray "
        f"from Python {per_ray:,.0f} rays/s ({batched / per_ray:.0f}x)"
    )
    if args.json:
        payload = {
            "date": stamp,
            "machine": machine(),
            "results": [asdict(r) for r in results],
            "rays_per_s": {"batched": batched, "pymunk_per_ray": per_ray},
        }
        atomic_write_json(args.json, payload, indent=2)
    return results


if __name__ == "__main__":
    main()
