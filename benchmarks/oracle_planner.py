"""How far the planner alone could drive with a perfect collision model, and where a model fails.

Two measurements on GCGHallway-v0, both with the true collision outcome of every candidate
sequence from :func:`gcg_envs.oracle.first_collisions_in_env`:

* ``oracle`` rows: random shooting scores its candidates with the true labels (minus the number
  of steps at or after the first collision, the collision preset's objective with exact
  probabilities) instead of a network. That is the distance a perfect model would reach with
  this planner: the ceiling of the learning benchmark's planner, and how it moves with K, the
  hold and the horizon. Variants are ``key=value`` lists: ``k`` (256), ``hold`` (2), ``h``
  (16), ``fresh`` (0: one fixed candidate set, as GCG's deterministic ``predict``; 1: new
  candidates at every step), ``margin`` (0 m: grows the car in the collision test).
* ``--model PATH``: a trained GCG model drives its own deterministic policy (the learning
  benchmark's evaluation planner), and at every plan the true outcomes of all its candidates are
  computed too. The report: how often the sequence the model picks collides within the horizon
  although a collision-free candidate was there (a planning error of the model), how often no
  candidate was free (a dead end the planner cannot leave), and how well the model's scores rank
  free candidates above colliding ones (the AUC over the candidates of a plan, averaged).

Usage::

    python -m benchmarks.oracle_planner --variants k=256 k=256,hold=1 k=4096 --episodes 10
    python -m benchmarks.oracle_planner --model docs/results/learn_gcg_average_amd/model_seed_0.zip
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from scipy.stats import rankdata

import gcg_envs  # noqa: F401 - registers the env ids
from benchmarks.options import add_episode_options, require_positive
from gcg_agent.planners import RandomShooting
from gcg_envs.oracle import first_collisions_in_env

#: Oracle variant keys and their defaults.
DEFAULTS: dict[str, float] = {"k": 256, "hold": 2, "h": 16, "fresh": 0, "margin": 0.0}
PLANNER_SEED = 0  # GCG's default planner_seed: its deterministic candidates


def parse_variant(text: str) -> dict[str, float]:
    """``"k=4096,hold=1"`` -> the settings, with :data:`DEFAULTS` for the keys not given."""
    settings = dict(DEFAULTS)
    for item in filter(None, text.split(",")):
        key, sep, value = item.partition("=")
        if not sep or key not in DEFAULTS:
            raise ValueError(
                f"variant {text!r}: item {item!r} must be key=value with key in {sorted(DEFAULTS)}"
            )
        try:
            settings[key] = float(value)
        except ValueError:
            raise ValueError(f"variant {text!r}: {key} = {value!r} is not a number") from None
    for key in ("k", "hold", "h"):
        if settings[key] != int(settings[key]) or settings[key] < 1:
            raise ValueError(f"variant {text!r}: {key} must be a whole number >= 1")
    if settings["fresh"] not in (0, 1):
        raise ValueError(f"variant {text!r}: fresh must be 0 (fixed candidates) or 1 (new ones)")
    if settings["hold"] > settings["h"]:
        raise ValueError(f"variant {text!r}: hold must be <= h")
    return settings


def oracle_episode(env: gym.Env, seed: int, settings: dict[str, float]) -> float:
    """Metres driven in episode ``reset(seed=seed)`` when every plan scores with true labels."""
    horizon, k = int(settings["h"]), int(settings["k"])
    planner = RandomShooting(env.action_space, horizon, k, hold=int(settings["hold"]))
    stream = th.Generator().manual_seed(PLANNER_SEED + 1)

    def score(candidates: th.Tensor) -> th.Tensor:
        first = first_collisions_in_env(env, candidates[0].numpy(), settings["margin"])
        return th.as_tensor(first - horizon, dtype=th.float32)[None]  # minus the labels' sum

    env.reset(seed=seed)
    while True:
        generator = stream if settings["fresh"] else th.Generator().manual_seed(PLANNER_SEED)
        best, _ = planner.plan(score, 1, generator, th.device("cpu"))
        action = best[0, 0].numpy().astype(np.float32)
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return float(info["distance"])


class RecordingPlanner:
    """Wraps a planner and keeps the candidates and scores of its last plan."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.last: tuple[th.Tensor, th.Tensor] | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def plan(self, score: Any, *args: Any, **kwargs: Any) -> tuple[th.Tensor, Any]:
        def recording(candidates: th.Tensor) -> th.Tensor:
            scores = score(candidates)
            self.last = (candidates, scores)
            return scores

        return self.inner.plan(recording, *args, **kwargs)


def ranking_auc(scores: np.ndarray, free: np.ndarray) -> float | None:
    """Probability that a free candidate scores above a colliding one (ties count half);
    None when the plan has only one kind."""
    n_free, n_hit = int(free.sum()), int((~free).sum())
    if not n_free or not n_hit:
        return None
    ranks = rankdata(scores)  # 1-based, ties get their average rank
    return float((ranks[free].sum() - n_free * (n_free + 1) / 2) / (n_free * n_hit))


def model_episode(model: Any, env: gym.Env, seed: int) -> dict[str, Any]:
    """One deterministic episode of ``model`` with the true outcome of every plan's candidates."""
    recorder = RecordingPlanner(model.policy.planner)
    model.policy.planner = recorder
    try:
        obs, _ = env.reset(seed=seed)
        plans = []
        while True:
            action, _ = model.predict(obs, deterministic=True)
            assert recorder.last is not None
            candidates, scores = recorder.last
            first = first_collisions_in_env(env, candidates[0].numpy())
            s = scores[0].numpy()
            chosen = int(np.argmax(s))
            horizon = candidates.shape[-2]
            free = first == horizon
            plans.append(
                {
                    "chosen_first": int(first[chosen]),
                    "free_fraction": float(free.mean()),
                    "predicted": float(-s[chosen]),  # the model's summed collision probability
                    "true": float(horizon - first[chosen]),  # the true labels' sum
                    "auc": ranking_auc(s, free),
                }
            )
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                return {
                    "distance": float(info["distance"]),
                    "crashed": bool(terminated),
                    "plans": plans,
                }
    finally:
        model.policy.planner = recorder.inner


def summarise_model(episodes: list[dict[str, Any]], horizon: int) -> dict[str, Any]:
    """Per-plan rates over all episodes, and the last plans before each crash."""
    plans = [p for e in episodes for p in e["plans"]]
    picked_hit = np.array([p["chosen_first"] < horizon for p in plans])
    any_free = np.array([p["free_fraction"] > 0 for p in plans])
    aucs = [p["auc"] for p in plans if p["auc"] is not None]
    crashed = [e for e in episodes if e["crashed"]]
    return {
        "mean_distance": float(np.mean([e["distance"] for e in episodes])),
        "distances": [e["distance"] for e in episodes],
        "plans": len(plans),
        "picked_colliding_with_free_available": float(np.mean(picked_hit & any_free)),
        "no_free_candidate": float(np.mean(~any_free)),
        "mean_free_fraction": float(np.mean([p["free_fraction"] for p in plans])),
        "mean_auc": float(np.mean(aucs)) if aucs else None,
        "mean_predicted_of_chosen": float(np.mean([p["predicted"] for p in plans])),
        "mean_true_of_chosen": float(np.mean([p["true"] for p in plans])),
        # How many steps ahead the picked sequence first collides; index H: it does not.
        "chosen_first_histogram": np.bincount(
            [p["chosen_first"] for p in plans], minlength=horizon + 1
        ).tolist(),
        "crashes": len(crashed),
        # For each crash: in the last 8 plans, was a free candidate there, and did the pick hit?
        "before_crash": [
            [
                {"free": p["free_fraction"] > 0, "picked_hit": p["chosen_first"] < horizon}
                for p in e["plans"][-8:]
            ]
            for e in crashed
        ],
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", nargs="+", default=["k=256"])
    parser.add_argument("--model", type=Path, help="diagnose this GCG model instead")
    add_episode_options(parser)
    args = parser.parse_args(argv)
    require_positive(parser, args, ("episodes", "threads"))
    th.set_num_threads(args.threads)
    env = gym.make(args.env)
    seeds = [args.eval_seed + i for i in range(args.episodes)]
    result: dict[str, Any] = {"env": args.env, "eval_seed": args.eval_seed}
    if args.model is not None:
        from gcg_agent import GCG

        model = GCG.load(args.model, device="cpu")
        start = time.perf_counter()
        episodes = [model_episode(model, env, seed) for seed in seeds]
        summary = summarise_model(episodes, model.horizon)
        summary["seconds"] = time.perf_counter() - start
        result.update(model=str(args.model), summary=summary)
        print(json.dumps({k: v for k, v in summary.items() if k != "before_crash"}, indent=1))
    else:
        rows = []
        for variant in args.variants:
            settings = parse_variant(variant)
            start = time.perf_counter()
            distances = [oracle_episode(env, seed, settings) for seed in seeds]
            rows.append(
                {
                    "variant": variant,
                    "settings": settings,
                    "mean_distance": float(np.mean(distances)),
                    "distances": distances,
                    "seconds": time.perf_counter() - start,
                }
            )
            print(f"{variant:28s} {np.mean(distances):6.1f} m  {np.round(distances).tolist()}")
        result["rows"] = rows
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
