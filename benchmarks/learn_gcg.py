"""Learning benchmark: GCG (collision preset) on GCGHallway-v0, evaluated as it learns.

Trains one run per seed for ``--steps`` env steps and every ``--eval-every`` steps evaluates the
deterministic planner on ``--eval-episodes`` episodes run side by side in separate envs (each
capped at 1000 steps = 500 m; ``--eval-hold`` sets the evaluation planner's hold). Writes one
JSON per seed (atomically) and a learning-curve PNG.

Usage::

    python -m benchmarks.learn_gcg --seeds 0 1 2 --steps 50000 --out results/learn_gcg
    # docs/benchmarks.md's main command (run there as one invocation per seed):
    python -m benchmarks.learn_gcg --seeds 0 1 2 --steps 50000 --learning-rate 3e-4 --hold 2 \\
        --learning-starts 20000 --average-tau 0.001 --threads 2 --out results/learn_gcg
    python -m benchmarks.learn_gcg --plot results/learn_gcg   # only redraw the curve
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import LinearSchedule

import gcg_envs
from benchmarks.eval_planners import planner_of
from benchmarks.options import add_rnn_units_option, require_positive
from gcg_agent import GCG, PRESETS, PiecewiseSchedule
from gcg_agent.augmentation import ActionMirror
from gcg_agent.encoders import ConvEncoder
from gcg_agent.planners import Planner
from gcg_envs.evaluation import evaluate_distance_batched


class DistanceEval(BaseCallback):
    """Evaluates every ``every`` env steps and records the curve and training collisions.

    The ``episodes`` evaluation episodes run side by side, one env each, and the deterministic
    planner scores all their observations in one call per step. ``eval_planner``, if given,
    replaces the training planner during the evaluations.
    """

    def __init__(
        self, env_id: str, every: int, episodes: int, seed: int, eval_planner: Planner | None = None
    ) -> None:
        super().__init__()
        self.eval_planner = eval_planner
        self.eval_envs = [gym.make(env_id) for _ in range(episodes)]
        self.every, self.seed = every, seed
        self.curve: list[dict[str, Any]] = []
        self.train_collisions = 0
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        self.train_collisions += sum(bool(i.get("collision")) for i in self.locals["infos"])
        if self.num_timesteps % self.every == 0:
            begin = time.perf_counter()
            distances = self.evaluate()
            point = {
                "env_steps": self.num_timesteps,
                "mean_distance": float(np.mean(distances)),
                "distances": distances,
                "train_collisions": self.train_collisions,
                "wall_clock_s": time.perf_counter() - self.start,
                "eval_s": time.perf_counter() - begin,
            }
            self.curve.append(point)
            print(
                f"  seed {self.seed} step {self.num_timesteps}: "
                f"{point['mean_distance']:.1f} m, {self.train_collisions} train collisions, "
                f"{point['wall_clock_s']:.0f} s",
                flush=True,
            )
        return True

    def evaluate(self) -> list[float]:
        """Metres driven in each evaluation episode by the model's deterministic plans, with
        ``eval_planner`` in place of the training planner if one is given."""
        policy = self.model.policy
        training_planner = policy.planner
        if self.eval_planner is not None:
            policy.planner = self.eval_planner
        try:
            return evaluate_distance_batched(
                self.eval_envs,
                lambda obs: self.model.predict(obs, deterministic=True)[0],
                seed=10_000 + 100 * self.seed,
            )
        finally:
            policy.planner = training_planner

    def results(self) -> dict[str, Any]:
        """What the run's JSON records from the evaluations."""
        return {"curve": self.curve}


#: Builds the evaluation callback from (env_id, every, episodes, seed, eval_planner).
CallbackFactory = Callable[[str, int, int, int, Planner | None], DistanceEval]


def schedule_point(text: str) -> tuple[int, float]:
    """``"STEP:VALUE"`` -> (env step, noise std or epsilon), for ``--exploration-schedule``
    (GCG checks the steps and values)."""
    try:
        step, value = text.split(":")
        point = int(step), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not STEP:VALUE (an integer env step and a number, e.g. 25000:0.05)"
        ) from None
    return point


def policy_kwargs(args: argparse.Namespace) -> dict[str, Any] | None:
    """GCGPolicy's keyword arguments from ``--weight-decay``, ``--rnn-units``,
    ``--conv-kernels`` and ``--conv-strides`` (None: its defaults)."""
    kwargs: dict[str, Any] = {}
    if args.weight_decay:
        kwargs |= {
            "optimizer_class": th.optim.AdamW,
            "optimizer_kwargs": {"weight_decay": args.weight_decay},
        }
    if args.rnn_units is not None:
        kwargs["rnn_units"] = args.rnn_units
    layers = {
        name: tuple(value)
        for name, value in (("kernels", args.conv_kernels), ("strides", args.conv_strides))
        if value is not None
    }
    if layers:  # the ones not given keep ConvEncoder's defaults, NatureCNN's layers
        kwargs["features_extractor_class"] = ConvEncoder
        kwargs["features_extractor_kwargs"] = layers
    return kwargs or None


def run_seed(
    args: argparse.Namespace, seed: int, make_callback: CallbackFactory = DistanceEval
) -> dict[str, Any]:
    th.set_num_threads(args.threads)
    env = gym.make(args.env)
    model = GCG(
        "CnnPolicy",
        env,
        preset="collision",
        horizon=args.horizon,
        num_samples=args.num_samples,
        learning_starts=args.learning_starts,
        random_steps=args.random_steps,
        random_hold=args.random_hold,
        gradient_steps=args.gradient_steps,
        batch_size=args.batch_size,
        learning_rate=(
            args.learning_rate
            if args.lr_schedule == "constant"
            else LinearSchedule(args.learning_rate, 0.0, 1.0)
        ),
        planner=args.planner,
        planner_kwargs=(
            {"iterations": args.cem_iterations, "elites": args.cem_elites}
            if args.planner == "cem"
            else {"hold": args.hold}
        ),
        replan_interval=args.replan_interval,
        average_tau=args.average_tau,
        explore_with_average=args.explore_with_average,
        augment_shift=args.augment_shift,
        augment_mirror=args.augment_mirror,
        replay_buffer_kwargs={"collision_fraction": args.collision_fraction},
        ensemble_size=args.ensemble_size,
        dropout=args.dropout,
        mc_samples=args.mc_samples,
        risk_lambda=args.risk_lambda,
        exploration_schedule=args.exploration_schedule,
        policy_kwargs=policy_kwargs(args),
        seed=seed,
        device="cpu",
    )
    eval_planner = None if args.eval_hold is None else planner_of(f"hold:{args.eval_hold}", model)
    callback = make_callback(args.env, args.eval_every, args.eval_episodes, seed, eval_planner)
    start = time.perf_counter()
    model.learn(args.steps, callback=callback)
    if args.save:
        model.save(args.out / f"model_seed_{seed}")
    return {
        "seed": seed,
        "env": args.env,
        "settings": {k: v for k, v in vars(args).items() if k not in ("seeds", "out", "plot")},
        **callback.results(),
        "wall_clock_s": time.perf_counter() - start,
        "date": dt.date.today().isoformat(),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "versions": {"gcg_nav": gcg_envs.__version__, "torch": th.__version__},
    }


def plot(out: Path) -> Path:
    """Mean evaluation distance vs env steps, one line per seed and their mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [json.loads(p.read_text()) for p in sorted(out.glob("seed_*.json"))]
    if not runs:
        raise FileNotFoundError(f"no seed_*.json results in {out}")
    # Results written before --horizon existed ran the collision preset's horizon.
    preset_horizon = PRESETS["collision"]["horizon"]
    horizons = sorted({r["settings"].get("horizon", preset_horizon) for r in runs})
    fig, ax = plt.subplots(figsize=(6.5, 4))
    curves = []
    for run in runs:
        steps = [p["env_steps"] for p in run["curve"]]
        values = [p["mean_distance"] for p in run["curve"]]
        curves.append(values)
        ax.plot(steps, values, alpha=0.4, label=f"seed {run['seed']}")
    length = min(len(c) for c in curves)
    ax.plot(steps[:length], np.mean([c[:length] for c in curves], axis=0), "k", lw=2, label="mean")
    ax.axhline(300, color="gray", ls="--", lw=1, label="target 300 m")
    ax.set(
        xlabel="env steps",
        ylabel="mean eval distance before collision [m]",
        title=f"GCG (collision, H={'/'.join(map(str, horizons))}) on GCGHallway-v0",
        ylim=(0, 510),
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "learning_curve.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None, make_callback: CallbackFactory = DistanceEval) -> None:
    """Run the benchmark; ``make_callback`` lets an ablation evaluate more at each point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="GCGHallway-v0")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument(
        "--horizon",
        type=int,
        default=PRESETS["collision"]["horizon"],
        help="H, actions per planned sequence (default: the collision preset's, the paper's 16)",
    )
    parser.add_argument("--num-samples", type=int, default=256)
    parser.add_argument("--gradient-steps", type=int, default=1)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--learning-rate", type=float, default=1e-4)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument(
        "--random-steps",
        type=int,
        help="env steps of uniformly random actions at the start (GCG's random_steps; "
        "default: --learning-starts)",
    )
    parser.add_argument(
        "--random-hold",
        type=int,
        default=1,
        help="env steps each random action before --learning-starts is held (GCG's "
        "random_hold; default 1: a new draw every step, the paper's)",
    )
    parser.add_argument(
        "--lr-schedule",
        choices=["constant", "linear"],
        default="constant",
        help="linear: decay the learning rate to 0 at the last step",
    )
    parser.add_argument(
        "--weight-decay",
        type=float,
        default=0.0,
        help="train with AdamW and this decoupled weight decay (0: Adam, no decay)",
    )
    parser.add_argument(
        "--exploration-schedule",
        nargs="+",
        metavar="STEP:VALUE",
        type=schedule_point,
        help="exploration at these env steps, linear in between: the Gaussian noise std of "
        "continuous actions or the epsilon of discrete ones (GCG's exploration_schedule; "
        "default: GCG's, for GCGHallway-v0 0:0.25 25000:0.05 50000:0.005)",
    )
    add_rnn_units_option(parser)
    for name, default in (("kernels", "8 4 3"), ("strides", "4 2 1")):
        parser.add_argument(
            f"--conv-{name}",
            type=int,
            nargs=3,
            metavar="N",
            help=f"the image encoder's three convolution {name} (gcg_agent.encoders.ConvEncoder; "
            f"default: NatureCNN's, {default})",
        )
    parser.add_argument(
        "--average-tau",
        type=float,
        default=0.0,
        help="evaluate with a running average of the weights (GCG's average_tau; 0: online)",
    )
    parser.add_argument(
        "--explore-with-average",
        action="store_true",
        help="explore with the averaged weights too (GCG's explore_with_average; needs "
        "--average-tau above 0)",
    )
    parser.add_argument(
        "--augment-shift",
        type=int,
        default=0,
        help="shift training images by up to this many pixels (GCG's augment_shift; 0: off)",
    )
    parser.add_argument(
        "--augment-mirror",
        type=int,
        nargs="+",
        metavar="ENTRY",
        help="mirror half the training windows left-right, negating these action entries "
        "(GCG's augment_mirror, e.g. 0: the steering; default: off)",
    )
    parser.add_argument(
        "--collision-fraction",
        type=float,
        default=0.0,
        help="draw this fraction of each batch from windows that contain a collision "
        "(SequenceReplayBuffer's collision_fraction, in [0, 1]; 0: uniform windows)",
    )
    parser.add_argument(
        "--ensemble-size",
        type=int,
        default=1,
        help="bootstrap ensemble of this many collision models (GCG's ensemble_size; 1: one)",
    )
    parser.add_argument(
        "--dropout",
        type=float,
        default=0.0,
        help="drop probability before the last layer of the collision head (GCG's dropout; "
        "0: none)",
    )
    parser.add_argument(
        "--mc-samples",
        type=int,
        default=1,
        help="dropout passes per plan (GCG's mc_samples; needs --dropout > 0)",
    )
    parser.add_argument(
        "--risk-lambda",
        type=float,
        default=0.0,
        help="plan with sigmoid(mean + lambda x std) of the members' and dropout passes' "
        "logits (GCG's risk_lambda; 0: their mean)",
    )
    parser.add_argument("--planner", default="random_shooting", choices=["random_shooting", "cem"])
    parser.add_argument("--hold", type=int, default=1, help="random shooting: steps per action")
    parser.add_argument(
        "--replan-interval",
        type=int,
        default=1,
        help="env steps between plans while training (GCG's replan_interval; 1: every step)",
    )
    parser.add_argument(
        "--eval-hold",
        type=int,
        help="random shooting: steps per action at evaluation (default: --hold)",
    )
    parser.add_argument("--cem-iterations", type=int, default=3)
    parser.add_argument("--cem-elites", type=int, default=16)
    parser.add_argument("--save", action="store_true", help="also save each seed's model")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run")
    parser.add_argument("--out", type=Path, default=Path("results/learn_gcg"))
    parser.add_argument("--plot", type=Path, help="only redraw the curve of this folder")
    args = parser.parse_args(argv)
    if args.plot:
        print(plot(args.plot))
        return
    require_positive(
        parser,
        args,
        (
            "steps",
            "eval_every",
            "eval_episodes",
            "threads",
            "mc_samples",
            "ensemble_size",
            "horizon",
            "random_hold",
            "rnn_units",
        ),
    )
    for name in ("learning_starts", "random_steps"):
        value = getattr(args, name)
        if value is not None and value < 0:
            parser.error(f"--{name.replace('_', '-')} must be >= 0, got {value}")
    if args.explore_with_average and not args.average_tau > 0:
        parser.error(f"--explore-with-average needs --average-tau above 0, got {args.average_tau}")
    # The env's action space for the checks that need it: built once, and only if one does.
    needs_space = args.exploration_schedule is not None or args.augment_mirror is not None
    action_space = gym.make(args.env).action_space if needs_space else None
    if args.exploration_schedule is not None:
        try:
            GCG._check_exploration(PiecewiseSchedule(args.exploration_schedule), action_space)
        except ValueError as error:
            parser.error(f"--exploration-schedule: {error}")
    if args.steps % args.eval_every:
        parser.error(
            f"--steps {args.steps} must be a multiple of --eval-every {args.eval_every}, "
            "so that the last evaluation is at the last step"
        )
    if args.augment_mirror is not None:
        try:
            ActionMirror(action_space, args.augment_mirror)
        except ValueError as error:
            parser.error(f"--augment-mirror: {error}")
    if not (math.isfinite(args.weight_decay) and args.weight_decay >= 0.0):
        parser.error(f"--weight-decay must be a finite number >= 0, got {args.weight_decay}")
    if not 0.0 <= args.collision_fraction <= 1.0:
        parser.error(f"--collision-fraction must be in [0, 1], got {args.collision_fraction}")
    try:
        GCG._check_uncertainty(1, args.dropout, args.mc_samples, args.risk_lambda, 0.0)
    except ValueError as error:
        parser.error(f"--dropout, --mc-samples, --risk-lambda: {error}")
    for name in ("hold", "eval_hold"):
        value = getattr(args, name)
        if value is not None and not 1 <= value <= args.horizon:
            parser.error(
                f"--{name.replace('_', '-')} must be in [1, --horizon {args.horizon}], got {value}"
            )
    if args.eval_hold is not None and args.planner != "random_shooting":
        raise ValueError(f"--eval-hold needs --planner random_shooting, got {args.planner!r}")
    args.out.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        result = run_seed(args, seed, make_callback)
        path = args.out / f"seed_{seed}.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(result, indent=1))
        tmp.replace(path)
        print(
            f"seed {seed}: final {result['curve'][-1]['mean_distance']:.1f} m, "
            f"{result['wall_clock_s'] / 60:.1f} min",
            flush=True,
        )
    print(plot(args.out))


if __name__ == "__main__":
    main()
