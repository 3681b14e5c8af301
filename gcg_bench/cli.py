"""``gcg-bench``: compare GCG with SB3 DQN, N-step DQN and PPO on the navigation envs.

Examples::

    gcg-bench run --algos gcg,gcg-double-q,gcg-nstep,dqn,dqn-nstep,ppo \\
        --envs GCGHallwayDiscrete-v0 --seeds 0-4 --steps 50000 --out results/
    gcg-bench report results/
    gcg-bench list
    gcg-bench enjoy GCGHallway3D-v0 --frames 200      # a GIF of its pretrained GCG driving

``--seeds`` names seeds: ``100`` is seed 100, ``10-14`` seeds 10 to 14, ``1,5-7`` seeds 1, 5, 6
and 7; ``--n-seeds 5`` is seeds 0-4 (default: seeds 0-2). ``run`` prints its plan in one line,
skips finished runs and resumes interrupted ones from their last checkpoint, so the same command
can be repeated after a crash, ``kill -9`` or Ctrl-C; with ``--keep-checkpoint`` a finished run
also continues when the command asks for more ``--steps``. Everything is checked before the
first run starts: names, algorithm/env pairs, hyperparameters (each algorithm is built once on
its env), existing result files, and runs that another live ``gcg-bench`` is training (one
writer per run: the command is refused, naming that process). Its workers end with it, even
when it is killed.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import sys
from pathlib import Path
from typing import Any

from gcg_bench.backends import BACKENDS
from gcg_bench.build_check import check_build
from gcg_bench.hyperparams import load_hyperparams, parse_overrides, sections
from gcg_bench.registry import (
    ALGOS,
    BUILTIN_ALGOS,
    ENVS,
    algo_from_class,
    check_supported,
    load_entry_points,
    register,
)
from gcg_bench.results import RunHeldError, check_each, holder_of, load_results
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


#: The default seeds when neither --seeds nor --n-seeds is given.
_DEFAULT_SEEDS = [0, 1, 2]
_SEEDS_ALLOWED = "seeds >= 0 as N, A-B (A <= B) or a list of those, e.g. 100, 10-14 or 1,5-7"


def _seeds(text: str) -> list[int]:
    """``100`` -> seed 100; ``10-14`` -> seeds 10..14; ``3,7`` and ``1,5-7`` -> those seeds.

    One trailing comma is allowed (``13,`` -> seed 13), as in commands recorded before ``--seeds``
    stopped taking a count.
    """
    items = text[:-1] if text.endswith(",") else text
    seeds: list[int] = []
    for item in items.split(","):
        match = re.fullmatch(r"\s*([0-9]+)\s*(?:-\s*([0-9]+)\s*)?", item)
        if match is None:
            raise argparse.ArgumentTypeError(f"{text!r} is not allowed: give {_SEEDS_ALLOWED}")
        first = int(match[1])
        last = first if match[2] is None else int(match[2])
        if last < first:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not allowed: the range {item.strip()} is empty (A-B needs A <= B)"
            )
        seeds.extend(range(first, last + 1))
    twice = sorted({seed for seed in seeds if seeds.count(seed) > 1})
    if twice:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not allowed: names seed(s) {twice} more than once (each seed once)"
        )
    return seeds


def _seed_text(seeds: list[int]) -> str:
    """``[1, 5, 6, 7]`` -> ``"1,5-7"``: the seeds as ``--seeds`` takes them."""
    parts, start = [], 0
    for i in range(1, len(seeds) + 1):
        if i == len(seeds) or seeds[i] != seeds[i - 1] + 1:
            run = seeds[start:i]
            parts.append(f"{run[0]}-{run[-1]}" if len(run) > 2 else ",".join(map(str, run)))
            start = i
    return ",".join(parts)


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
    run.add_argument(
        "--algos",
        type=_names,
        default=_names("gcg,gcg-double-q,gcg-nstep"),
        help="algorithms: names of `gcg-bench list`, or module:Class of your own (with "
        "--conf-file; docs/protocol.md)",
    )
    run.add_argument(
        "--conf-file",
        default=None,
        metavar="PATH",
        help="the hyperparameter YAML of the module:Class algorithms (rl-baselines3-zoo's format)",
    )
    run.add_argument("--envs", type=_names, default=["GCGHallwayDiscrete-v0"])
    seeds = run.add_mutually_exclusive_group()
    seeds.add_argument(
        "--seeds",
        type=_seeds,
        metavar="SEEDS",
        help="seeds: 100 (seed 100), 10-14 (a range), 1,5-7 (a list); default 0-2",
    )
    seeds.add_argument(
        "--n-seeds", type=_positive, metavar="N", help="the seeds 0 to N-1 (--n-seeds 5: 0-4)"
    )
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
    report.add_argument("out", type=Path, help="the results folder; report.md goes here")
    report.add_argument(
        "more",
        type=Path,
        nargs="*",
        help="more results folders reported with OUT (e.g. earlier runs of the same cells)",
    )
    report.add_argument(
        "--reference",
        default="gcg",
        help="algo compared with the others (on an env it did not run on, the env's GCG of record)",
    )
    commands.add_parser("list", help="show the algorithms, envs and their settings")
    enjoy = commands.add_parser(
        "enjoy", help="write a GIF of a pretrained or saved agent driving an env"
    )
    enjoy.add_argument("env", help="a gcg-bench env id, e.g. GCGHallway3D-v0")
    enjoy.add_argument(
        "--algo",
        default=None,
        help="the pretrained agent's algorithm (default: the env's GCG); with an SB3 zip as "
        "--model, the algorithm that saved it",
    )
    enjoy.add_argument(
        "--model",
        type=Path,
        default=None,
        help="a gcg-bench export (.pt) or an SB3 zip instead of the packaged agent",
    )
    enjoy.add_argument("--frames", type=_positive, default=200, help="env steps to record")
    enjoy.add_argument("--seed", type=int, default=0, help="seed of the env's reset")
    enjoy.add_argument("--out", type=Path, default=None, help="GIF path (default <algo>_<env>.gif)")
    export = commands.add_parser(
        "export", help="write a finished run as a pretrained agent (.pt + .json, no pickle)"
    )
    export.add_argument("result", type=Path, help="a run's seed_<n>.json (its zip beside it)")
    export.add_argument(
        "--out", type=Path, default=None, help="folder (default: the package's pretrained/)"
    )
    return parser


def _seed_list(args: argparse.Namespace) -> list[int]:
    if args.seeds is not None:
        return list(args.seeds)
    return list(range(args.n_seeds)) if args.n_seeds is not None else list(_DEFAULT_SEEDS)


def _resolve_algos(args: argparse.Namespace) -> None:
    """Register the ``module:Class`` algorithms of ``--algos`` and name them as registered."""
    from_class = [name for name in args.algos if ":" in name]
    if args.conf_file is not None and not from_class:
        raise ValueError(
            f"--conf-file {args.conf_file} is for module:Class algorithms; the named ones read "
            f"their own files (gcg-bench list)"
        )
    args.algos = [
        register(algo_from_class(name, args.conf_file)).name if ":" in name else name
        for name in args.algos
    ]


def _plan(args: argparse.Namespace) -> list[RunTask]:
    _resolve_algos(args)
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
            algo_spec=None if algo in BUILTIN_ALGOS else ALGOS[algo],
        )
        for env_id in args.envs
        for algo in args.algos
        for seed in _seed_list(args)
    ]


def _check_builds(tasks: list[RunTask]) -> None:
    """Build every planned (algo, env) once with its merged hyperparameters (a few tenths of a
    second each, :func:`gcg_bench.build_check.check_build`).

    :raises ValueError: ``"<algo> on <env>: <message>"`` for the first one that cannot be built.
    """
    for (algo, env_id), hyperparams in {(t.algo, t.env): t.hyperparams for t in tasks}.items():
        check_build(algo, env_id, hyperparams)


def _check_not_held(tasks: list[RunTask]) -> None:
    """Refuse the command if another live process trains one of ``tasks`` (its lock is held);
    a lock file left by a dead process is taken over.

    :raises RunHeldError: one line per held run, naming the holder's pid and host.
    """
    held = [text for task in tasks if (text := holder_of(task.lock)) is not None]
    if len(held) == 1:
        raise RunHeldError(f"{held[0]}; nothing was run")
    if held:
        raise RunHeldError(f"{len(held)} runs are held, nothing was run:\n  " + "\n  ".join(held))


def _run(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    tasks = _plan(args)
    _check_builds(tasks)
    statuses = check_each(tasks, task_status, "nothing was run")
    todo = [t for t, status in zip(tasks, statuses, strict=True) if status != "complete"]
    _check_not_held(todo)
    counts = {s: statuses.count(s) for s in ("complete", "resume", "new")}
    workers = min(args.workers, max(1, len(todo)))
    print(
        f"{len(tasks)} runs (algos {','.join(args.algos)} x envs {','.join(args.envs)} x seeds "
        f"{_seed_text(_seed_list(args))}, {args.steps} steps each): {counts['complete']} "
        f"complete (skipped), {counts['resume']} to resume, {counts['new']} new; backend "
        f"{args.backend}, {workers} workers",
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

    failed, held = [], []

    def on_done(task: RunTask, outcome: dict[str, Any]) -> None:
        runs_bar.update(1)
        if task.name in step_bars:
            step_bars.pop(task.name).close()
            slots.pop(task.name)
        if outcome["status"] == "failed":
            failed.append(outcome)
            tqdm.write(f"FAILED {task.name}:\n{outcome['error']}")
        elif outcome["status"] == "held":  # taken by another gcg-bench since the check above
            held.append(outcome)
            tqdm.write(f"HELD {task.name}, left to its holder: {outcome['error']}")
        else:
            tqdm.write(f"{outcome['status']}: {task.name} -> {outcome['path']}")

    BACKENDS[args.backend](todo, workers, on_progress, on_done, address=args.address)
    runs_bar.close()
    if failed or held:
        for kind, outcomes in (("failed", failed), ("held by another process", held)):
            if outcomes:
                names = ", ".join(o["name"] for o in outcomes)
                print(f"{len(outcomes)} of {len(todo)} runs {kind}: {names}")
        return 1
    print(f"all {len(tasks)} runs complete; next: gcg-bench report {args.out}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from gcg_bench.report import write_report

    results = [r for folder in args.more for r in load_results(folder)]
    if not args.more or any(Path(args.out).glob("*/*/seed_*.json")):
        results += load_results(args.out)  # OUT may hold no runs when MORE folders do
    runs = [(r["env"], r["algo"], r["seed"]) for r in results]
    twice = sorted({run for run in runs if runs.count(run) > 1})
    if twice:
        raise ValueError(
            f"{len(twice)} runs are in more than one folder (env, algo, seed): {twice[:5]}; "
            f"report each run once"
        )
    path = write_report(args.out, results, reference_algo=args.reference)
    print(path)
    return 0


def _enjoy(args: argparse.Namespace) -> int:
    from gcg_bench import pretrained
    from gcg_bench.animation import animate

    if args.env not in ENVS:
        raise ValueError(f"env {args.env!r} is not known: choose from {sorted(ENVS)}")
    if args.model is not None and args.model.suffix == ".zip":
        if args.algo is None:
            raise ValueError(f"--model {args.model} is an SB3 zip: name its --algo")
        check_supported([args.algo], [args.env])
        if not args.model.is_file():
            raise FileNotFoundError(f"--model {args.model}: no such file")
        cls: Any = ALGOS[args.algo].load_class()
        model = cls.load(args.model, device="cpu")
        algo = args.algo
    elif args.model is not None:
        data = pretrained.read(args.model)
        if data["env"] != args.env:
            raise ValueError(f"--model {args.model} drives {data['env']}, not {args.env}")
        model, algo = pretrained.load(args.env, path=args.model), str(data["algo"])
    else:
        algo = args.algo or pretrained.default_algo(args.env)
        model = pretrained.load(args.env, algo)
    out = args.out or Path(f"{algo}_{args.env}.gif")
    driven = animate(
        out, args.env, lambda obs: model.predict(obs, deterministic=True)[0], args.frames,
        seed=args.seed, label=f"camera (what {algo} sees)",
    )  # fmt: skip
    print(f"{out}: {args.frames} frames, {algo} drives {driven:.0f} m on {args.env}")
    return 0


def _export(args: argparse.Namespace) -> int:
    from gcg_bench import pretrained

    path = pretrained.export(args.result, args.out or pretrained.PRETRAINED_DIR)
    print(f"{path} ({path.stat().st_size / 1e6:.2f} MB) and {path.with_suffix('.json')}")
    return 0


def _list(_: argparse.Namespace) -> int:
    print("algorithms (hyperparameters: gcg_bench/hyperparams/<algo>.yml):")
    for name, spec in ALGOS.items():
        print(f"  {name:13s} {spec.description}")
        actions = "/".join(sorted(spec.actions))
        print(f"  {'':13s} {spec.cls}, fixed {spec.fixed}, actions: {actions}")
        for env_id, section in sections(name).items():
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
    handlers = {"run": _run, "report": _report, "list": _list, "enjoy": _enjoy, "export": _export}
    handler = handlers[args.command]
    try:
        load_entry_points()  # the algorithms of other packages (docs/protocol.md)
        return handler(args)
    except (ValueError, FileNotFoundError, RunHeldError) as error:
        parser.exit(2, f"gcg-bench {args.command}: error: {error}\n")
    except KeyboardInterrupt:
        parser.exit(130, "interrupted: run the same command again to resume\n")
