"""Hyperparameters of gcg-bench: one YAML file per algorithm with per-env sections.

Like rl-baselines3-zoo, ``gcg_bench/hyperparams/<algo>.yml`` holds a ``default`` section and
one section per env that overrides it. ``--set key=value`` (every selected algorithm) or
``--set algo.key=value`` (one algorithm) overrides both; values are parsed as YAML
(``--set gcg.num_samples=128``, ``--set ppo.clip_range=0.2``).

Runner keys (``policy``, ``n_envs``) are read by the runner; every other key must be a
constructor argument of the algorithm's class, checked before any run starts.
:func:`algo_kwargs` gives the constructor arguments the runner passes, so a script trains with
the same settings: ``GCG(env=env, **algo_kwargs("gcg", "GCGHallway-v0"))``.
"""

from __future__ import annotations

import inspect
import re
from pathlib import Path
from typing import Any

import yaml

from gcg_bench.registry import ALGOS, ENVS, check_supported

__all__ = [
    "HYPERPARAMS_DIR",
    "RUNNER_KEYS",
    "algo_kwargs",
    "constructor_kwargs",
    "load_hyperparams",
    "parse_overrides",
]

HYPERPARAMS_DIR = Path(__file__).parent / "hyperparams"
#: Keys the runner consumes instead of passing them to the algorithm.
RUNNER_KEYS = ("policy", "n_envs")
#: Constructor arguments the runner sets itself.
_RESERVED = ("env", "seed", "device", "verbose", "_init_setup_model")


class _Loader(yaml.SafeLoader):
    """YAML 1.1 reads ``1e-4`` (no dot) as a string; this loader reads it as a float."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _load(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: no arbitrary objects


def parse_overrides(items: list[str], algos: list[str]) -> dict[str, dict[str, Any]]:
    """``["gcg.num_samples=128", "batch_size=64"]`` -> ``{"gcg": {...}, ...}`` per algorithm.

    :raises ValueError: an item without ``=``, or naming an algorithm that is not selected.
    """
    out: dict[str, dict[str, Any]] = {algo: {} for algo in algos}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set {item!r}: expected key=value or algo.key=value")
        value = _load(raw)
        algo, dot, name = key.partition(".")
        if dot and algo in ALGOS:
            if algo not in out:
                raise ValueError(f"--set {item!r}: {algo} is not among the selected {algos}")
            out[algo][name] = value
        else:
            for algo in algos:
                out[algo][key] = value
    return out


def load_hyperparams(
    algo: str, env_id: str, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The merged, checked hyperparameters of ``algo`` on ``env_id``.

    :raises ValueError: a missing or malformed file, or a key the algorithm does not accept.
    """
    path = HYPERPARAMS_DIR / f"{algo}.yml"
    if not path.is_file():
        raise ValueError(f"no hyperparameter file for {algo}: expected {path}")
    data = _load(path.read_text()) or {}
    if not isinstance(data, dict) or not isinstance(data.get("default", {}), dict):
        raise ValueError(f"{path}: expected a mapping with a 'default' section")
    section = data.get(env_id) or {}
    params = {**data.get("default", {}), **section, **(overrides or {})}
    spec = ALGOS[algo]
    accepted = set(inspect.signature(spec.load_class()).parameters)
    reserved = {*_RESERVED, *spec.fixed, spec.collision_key_arg}
    allowed = (accepted - reserved) | set(RUNNER_KEYS)
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise ValueError(
            f"{algo} on {env_id}: hyperparameter(s) {unknown} not accepted "
            f"(set by the benchmark: {sorted(k for k in reserved if k)}; "
            f"allowed: {sorted(allowed)})"
        )
    n_envs = params.get("n_envs", 1)
    if not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"{algo} on {env_id}: n_envs = {n_envs!r} must be an integer >= 1")
    return params


def constructor_kwargs(algo: str, env_id: str, params: dict[str, Any]) -> dict[str, Any]:
    """The keyword arguments of ``algo``'s class for the merged hyperparameters ``params``: the
    policy (default ``"CnnPolicy"``), the algorithm's fixed settings (a GCG preset, DQN's
    ``n_steps``), the env's collision info key where the class takes one, and every
    non-runner key; not ``env``, ``seed``, ``device`` or ``verbose``."""
    spec = ALGOS[algo]
    kwargs: dict[str, Any] = {"policy": params.get("policy", "CnnPolicy"), **spec.fixed}
    if spec.collision_key_arg:
        kwargs[spec.collision_key_arg] = ENVS[env_id].collision_key
    kwargs.update({k: v for k, v in params.items() if k not in RUNNER_KEYS})
    return kwargs


def algo_kwargs(algo: str, env_id: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """What ``gcg-bench run`` passes to ``algo``'s class on ``env_id`` besides the env, the seed,
    ``device`` and ``verbose``, from ``hyperparams/<algo>.yml`` and ``overrides``::

        from gcg_agent import GCG
        from gcg_bench.hyperparams import algo_kwargs

        model = GCG(env=gym.make("GCGHallway-v0"), **algo_kwargs("gcg", "GCGHallway-v0"))

    The runner-only ``n_envs`` is left out: build that many envs (``make_vec_env``) yourself.

    :raises ValueError: an unknown algorithm or env, a pair the registry does not support, or
        as :func:`load_hyperparams`.
    """
    check_supported([algo], [env_id])
    return constructor_kwargs(algo, env_id, load_hyperparams(algo, env_id, overrides))
