"""Hyperparameters of gcg-bench: one YAML file per algorithm in rl-baselines3-zoo's format.

``gcg_bench/hyperparams/<algo>.yml`` has one section per env id with ``policy``, ``n_timesteps``
(the budget in env steps) and the constructor arguments; shared values go through YAML anchors
and merge keys (``<<: *defaults``). A top-level key that starts with ``.`` (``.defaults``) only
holds anchors: it is no env id, so neither gcg-bench nor the zoo runs it. The files are read
with ``yaml.safe_load``, as the zoo reads them, so that
``python -m rl_zoo3.train --algo dqn --env GCGHallwayDiscrete-v0 --gym-packages gcg_envs
--conf-file gcg_bench/hyperparams/dqn.yml`` trains with the same settings.

``--set key=value`` (every selected algorithm) or ``--set algo.key=value`` (one algorithm)
overrides a section; values are parsed as YAML (``--set gcg.num_samples=128``,
``--set ppo.clip_range=0.2``). Runner keys (``policy``, ``n_envs``, ``n_timesteps``) are read by
the runner; every other key must be a constructor argument of the algorithm's class, checked
before any run starts. ``n_timesteps`` is the zoo's budget (:func:`n_timesteps`): a run of
``gcg-bench run`` lasts ``--steps``, so the loaded hyperparameters (and the run records) leave it
out. :func:`algo_kwargs` gives the constructor arguments the runner passes, so a script trains
with the same settings: ``GCG(env=env, **algo_kwargs("gcg", "GCGHallway-v0"))``.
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
    "REQUIRED_KEYS",
    "RUNNER_KEYS",
    "algo_kwargs",
    "constructor_kwargs",
    "load_hyperparams",
    "n_timesteps",
    "parse_overrides",
    "sections",
]

HYPERPARAMS_DIR = Path(__file__).parent / "hyperparams"
#: Keys the runner consumes instead of passing them to the algorithm.
RUNNER_KEYS = ("policy", "n_envs", "n_timesteps")
#: Keys every env section has, as rl-baselines3-zoo requires.
REQUIRED_KEYS = ("policy", "n_timesteps")
#: Constructor arguments the runner sets itself.
_RESERVED = ("env", "seed", "device", "verbose", "_init_setup_model")
#: What YAML 1.1 reads as a string although it looks like a float: an exponent without a dot.
_FLOAT_WITHOUT_DOT = re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")


class _Loader(yaml.SafeLoader):
    """For ``--set`` values only: reads ``1e-4`` (no dot, a string to YAML 1.1) as a float.

    The files are read with plain ``yaml.safe_load``, as rl-baselines3-zoo reads them.
    """


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_WITHOUT_DOT, list("-+0123456789"))


def _path(algo: str) -> Path:
    spec = ALGOS.get(algo)
    if spec is not None and spec.hyperparams is not None:
        return Path(spec.hyperparams)
    return HYPERPARAMS_DIR / f"{algo}.yml"


def parse_overrides(items: list[str], algos: list[str]) -> dict[str, dict[str, Any]]:
    """``["gcg.num_samples=128", "batch_size=64"]`` -> ``{"gcg": {...}, ...}`` per algorithm.

    :raises ValueError: an item without ``=``, or naming an algorithm that is not selected.
    """
    out: dict[str, dict[str, Any]] = {algo: {} for algo in algos}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set {item!r}: expected key=value or algo.key=value")
        value = yaml.load(raw, Loader=_Loader)  # a SafeLoader subclass: no arbitrary objects
        algo, dot, name = key.partition(".")
        if dot and algo in ALGOS:
            if algo not in out:
                raise ValueError(f"--set {item!r}: {algo} is not among the selected {algos}")
            out[algo][name] = value
        else:
            for algo in algos:
                out[algo][key] = value
    return out


def _check_numbers(path: Path, where: str, value: Any) -> None:
    """Refuse ``1e-4`` written without a dot: the zoo's loader would pass the string on."""
    if isinstance(value, dict):
        for key, item in value.items():
            _check_numbers(path, f"{where}.{key}", item)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_numbers(path, f"{where}[{i}]", item)
    elif isinstance(value, str) and _FLOAT_WITHOUT_DOT.match(value):
        raise ValueError(
            f"{path}: {where} = {value} is a string to yaml.safe_load (rl-baselines3-zoo's "
            f"loader): a YAML 1.1 float needs a dot, e.g. 1.0e-4"
        )


def sections(algo: str) -> dict[str, dict[str, Any]]:
    """The env sections of ``hyperparams/<algo>.yml`` by env id, as rl-baselines3-zoo reads them
    (``yaml.safe_load``, merge keys resolved); the anchor-only ``.``-keys are left out.

    :raises ValueError: a missing or malformed file, or a section without ``policy`` (a string)
        or ``n_timesteps`` (an integer >= 1).
    """
    path = _path(algo)
    if not path.is_file():
        raise ValueError(f"no hyperparameter file for {algo}: expected {path}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise ValueError(f"{path}: not valid YAML: {error}") from None
    expected = "one mapping per env id (rl-baselines3-zoo's format)"
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected {expected}, got {type(data).__name__}")
    out: dict[str, dict[str, Any]] = {}
    for key, section in data.items():
        if not isinstance(section, dict):
            raise ValueError(f"{path}: section {key!r} is {section!r}: expected {expected}")
        _check_numbers(path, str(key), section)
        if str(key).startswith("."):
            continue
        missing = [k for k in REQUIRED_KEYS if k not in section]
        if missing:
            raise ValueError(
                f"{path}: section {key} has no {' or '.join(missing)}: every env section needs "
                f"policy (e.g. CnnPolicy) and n_timesteps (the budget in env steps), written "
                f"there or merged from an anchor (<<: *defaults)"
            )
        budget = section["n_timesteps"]
        if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
            raise ValueError(
                f"{path}: section {key}: n_timesteps = {budget!r} must be an integer >= 1 "
                f"(env steps, e.g. 50000)"
            )
        if not isinstance(section["policy"], str):
            raise ValueError(
                f"{path}: section {key}: policy = {section['policy']!r} must be a policy name "
                f"(e.g. CnnPolicy)"
            )
        out[str(key)] = dict(section)  # a copy: aliased sections share one dict
    return out


def _section(algo: str, env_id: str) -> dict[str, Any]:
    found = sections(algo)
    if env_id not in found:
        if algo in ALGOS and env_id in ENVS:
            check_supported([algo], [env_id])  # an unsupported pair says so
        raise ValueError(
            f"{_path(algo)}: no section for {env_id}: expected a top-level '{env_id}:' with "
            f"policy, n_timesteps and the constructor arguments (sections: {sorted(found)})"
        )
    return found[env_id]


def n_timesteps(algo: str, env_id: str) -> int:
    """The budget [env steps] that ``hyperparams/<algo>.yml`` gives ``env_id``: what
    rl-baselines3-zoo trains for. ``gcg-bench run`` trains for ``--steps`` instead.

    :raises ValueError: as :func:`sections`, or no section for ``env_id``.
    """
    return int(_section(algo, env_id)["n_timesteps"])


def load_hyperparams(
    algo: str, env_id: str, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The checked hyperparameters of ``algo`` on ``env_id``: its section with ``overrides``,
    without ``n_timesteps`` (a run's budget is its ``steps``) and without the algorithm's fixed
    settings (a file may state them, as dqn-nstep.yml states ``n_steps: 5`` for the zoo).

    :raises ValueError: a missing or malformed file or section, a fixed setting with another
        value, or a key the algorithm does not accept.
    """
    section = _section(algo, env_id)
    spec = ALGOS[algo]
    path = _path(algo)
    for key, value in spec.fixed.items():
        if key in section and section[key] != value:
            raise ValueError(
                f"{path}: section {env_id}: {key} = {section[key]!r}, but {algo} fixes "
                f"{key} = {value!r}: remove it or write {value!r}"
            )
    if overrides and "n_timesteps" in overrides:
        raise ValueError(
            f"{algo} on {env_id}: n_timesteps is the zoo's budget; a gcg-bench run lasts --steps"
        )
    params = {k: v for k, v in section.items() if k != "n_timesteps" and k not in spec.fixed}
    params.update(overrides or {})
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

    The runner-only ``n_envs`` and ``n_timesteps`` are left out: build that many envs
    (``make_vec_env``) and pass the budget to ``learn()`` yourself.

    :raises ValueError: an unknown algorithm or env, a pair the registry does not support, or
        as :func:`load_hyperparams`.
    """
    check_supported([algo], [env_id])
    return constructor_kwargs(algo, env_id, load_hyperparams(algo, env_id, overrides))
