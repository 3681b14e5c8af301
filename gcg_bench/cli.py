"""``gcg-bench``: compare GCG with SB3 DQN, N-step DQN and PPO on the navigation envs.

Examples::

    gcg-bench run --algos gcg,gcg-double-q,gcg-nstep,dqn,dqn-nstep,ppo \\
        --envs GCGHallwayDiscrete-v0 --seeds 5 --steps 50000 --out results/
    gcg-bench report results/
    gcg-bench list

``run`` skips finished runs and resumes interrupted ones from their last checkpoint, so the same
command can be repeated after a crash or Ctrl-C; with ``--keep-checkpoint`` a finished run also
continues when the command asks for more ``--steps``. Everything is checked before the first run
starts: names, algorithm/env pairs, hyperparameters and existing result files.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path
from typing import Any

import yaml

from gcg_bench.backends import BACKENDS
from gcg_bench.hyperparams import HYPERPARAMS_DIR, load_hyperparams, parse_overrides
from gcg_bench.registry import ALGOS, ENVS, check_supported
from gcg_bench.results import check_each, load_results
from gcg_bench.runner import RunTask, task_status

__all__ = ["main"]


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not allowed: must be >= 1")
    return value


def _seeds(text: str) -> list[int]:
    """``5`` -> seeds 0..4; ``1,3,7`` -> those seeds."""
    try:
        if "," in text:
            seeds = [int(s) for s in text.split(",") if s.strip()]
        else:
            seeds = list(range(_positive(text)))
    except (ValueError, argparse.ArgumentTypeError):
        raise argparse.ArgumentTypeError(
            f"--seeds {text!r}: give a count (5 -> seeds 0..4) or a list (1,3,7)"
        ) from None
    if len(set(seeds)) != len(seeds) or any(s < 0 for s in seeds):
        raise argparse.ArgumentTypeError(f"--seeds {text!r}: seeds must be distinct and >= 0")
    return seeds


def _names(text: str) -> list[str]:
    return [name.strip() for name in text.split(",") if name.strip()]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gcg-bench",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="train and evaluate every (algo, env, seed)")
    run.add_argument("--algos", type=_names, default=_names("gcg,gcg-double-q,gcg-nstep"))
    run.add_argument("--envs", type=_names, default=["GCGHallwayDiscrete-v0"])
    run.add_argument("--seeds", type=_seeds, default=list(range(3)), help="count or list")
    run.add_argument("--steps", type=_positive, default=50_000, help="env steps per run")
    run.add_argument("--out", type=Path, default=Path("results"))
    run.add_argument("--eval-every", type=_positive, default=5000, help="env steps")
    run.add_argument("--eval-episodes", type=_positive, default=10)
    run.add_argument("--eval-max-steps", type=_positive, default=1000, help="cap per episode")
    run.add_argument("--checkpoint-every", type=_positive, help="env steps (default: --eval-every)")
    run.add_argument(
        "--keep-checkpoint",
        action="store_true",
        help="keep each finished run's last checkpoint (model and replay buffer), so that the "
        "same command with a larger --steps continues the runs",
    )
    run.add_argument("--workers", type=_positive, default=os.cpu_count() or 1)
    run.add_argument("--threads", type=_positive, default=1, help="torch threads per run")
    run.add_argument("--backend", choices=sorted(BACKENDS), default="local")
    run.add_argument("--address", help="Ray cluster address (ray backend; default: local)")
    run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="[ALGO.]KEY=VALUE",
        help="override a hyperparameter (YAML value), e.g. gcg.num_samples=128",
    )
    report = commands.add_parser("report", help="write report.md and plots from results")
    report.add_argument("out", type=Path)
    report.add_argument("--reference", default="gcg", help="algo compared with the others")
    commands.add_parser("list", help="show the algorithms, envs and their settings")
    return parser


def _plan(args: argparse.Namespace) -> list[RunTask]:
    check_supported(args.algos, args.envs)
    overrides = parse_overrides(args.overrides, args.algos)
    command = "gcg-bench " + shlex.join(sys.argv[1:]) if sys.argv[1:] else "gcg-bench run"
    return [
        RunTask(
            algo=algo,
            env=env_id,
            seed=seed,
            steps=args.steps,
            out=str(args.out),
            hyperparams=load_hyperparams(algo, env_id, overrides[algo]),
            eval_every=args.eval_every,
            eval_episodes=args.eval_episodes,
            eval_max_steps=args.eval_max_steps,
            checkpoint_every=args.checkpoint_every or args.eval_every,
            threads=args.threads,
            command=command,
            keep_checkpoint=args.keep_checkpoint,
        )
        for env_id in args.envs
        for algo in args.algos
        for seed in args.seeds
    ]


def _run(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    tasks = _plan(args)
    statuses = check_each(tasks, task_status, "nothing was run")
    todo = [t for t, status in zip(tasks, statuses, strict=True) if status != "complete"]
    counts = {s: statuses.count(s) for s in ("complete", "resume", "new")}
    print(
        f"{len(tasks)} runs: {counts['complete']} complete (skipped), {counts['resume']} to "
        f"resume, {counts['new']} new; backend {args.backend}, {args.workers} workers",
        flush=True,
    )
    runs_bar = tqdm(total=len(tasks), initial=counts["complete"], desc="runs", position=0)
    step_bars: dict[str, Any] = {}
    slots: dict[str, int] = {}  # bar line of each running run

    def on_progress(name: str, steps: int, total: int) -> None:
        if name not in step_bars:
            slot = next(i for i in range(1, len(slots) + 2) if i not in slots.values())
            slots[name] = slot
            step_bars[name] = tqdm(total=total, desc=name, position=slot, leave=False)
        step_bars[name].update(steps - step_bars[name].n)

    failed = []

    def on_done(task: RunTask, outcome: dict[str, Any]) -> None:
        runs_bar.update(1)
        if task.name in step_bars:
            step_bars.pop(task.name).close()
            slots.pop(task.name)
        if outcome["status"] == "failed":
            failed.append(outcome)
            tqdm.write(f"FAILED {task.name}:\n{outcome['error']}")
        else:
            tqdm.write(f"{outcome['status']}: {task.name} -> {outcome['path']}")

    workers = min(args.workers, max(1, len(todo)))
    BACKENDS[args.backend](todo, workers, on_progress, on_done, address=args.address)
    runs_bar.close()
    if failed:
        print(f"{len(failed)} of {len(todo)} runs failed: " + ", ".join(f["name"] for f in failed))
        return 1
    print(f"all {len(tasks)} runs complete; next: gcg-bench report {args.out}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from gcg_bench.report import write_report

    path = write_report(args.out, load_results(args.out), reference_algo=args.reference)
    print(path)
    return 0


def _list(_: argparse.Namespace) -> int:
    print("algorithms (hyperparameters: gcg_bench/hyperparams/<algo>.yml):")
    for name, spec in ALGOS.items():
        data = yaml.safe_load((HYPERPARAMS_DIR / f"{name}.yml").read_text())
        print(f"  {name:13s} {spec.description}")
        actions = "/".join(sorted(spec.actions))
        print(f"  {'':13s} {spec.cls}, fixed {spec.fixed}, actions: {actions}")
        print(f"  {'':13s} default: {data['default']}")
        for env_id, section in data.items():
            if env_id != "default" and section:
                print(f"  {'':13s} {env_id}: {section}")
    print("envs:")
    for env_id, env_spec in ENVS.items():
        runs = sorted(a for a, s in ALGOS.items() if env_spec.actions in s.actions)
        print(
            f"  {env_id:22s} {env_spec.actions} actions, collision key "
            f"{env_spec.collision_key!r}, algos: {','.join(runs)}"
        )
        if env_spec.make_kwargs:
            print(f"  {'':22s} gym.make kwargs: {env_spec.make_kwargs}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``gcg-bench`` console script and ``python -m gcg_bench``."""
    parser = _parser()
    args = parser.parse_args(argv)
    handler = {"run": _run, "report": _report, "list": _list}[args.command]
    try:
        return handler(args)
    except (ValueError, FileNotFoundError) as error:
        parser.exit(2, f"gcg-bench {args.command}: error: {error}\n")
    except KeyboardInterrupt:
        parser.exit(130, "interrupted: run the same command again to resume\n")
