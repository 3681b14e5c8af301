"""What gcg-bench can run: the algorithms, the envs, and which algorithm runs on which env.

An algorithm is a class plus fixed settings (a GCG preset, DQN's ``n_steps``); its tunable
hyperparameters live in ``gcg_bench/hyperparams/<algo>.yml`` (or the file its spec names).
Algorithms of other packages join without editing gcg-bench (docs/protocol.md): through the
entry point group ``gcg_bench.algorithms`` (each entry an :class:`AlgoSpec`, or a callable
returning one, named as the entry) or as ``module:Class`` on the command line
(:func:`algo_from_class`); :func:`register` adds either. An env is a Gymnasium id plus
the ``gym.make`` keyword arguments, the info key of its collision label and the info key of the
speed at a collision. Every env's info reports ``distance`` (metres driven this episode): our
hallways do so themselves, highway-env through :class:`DistanceInfo`.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any, SupportsFloat

import gymnasium as gym
from gymnasium import spaces

__all__ = [
    "ALGOS", "BUILTIN_ALGOS", "ENTRY_POINT_GROUP", "ENVS", "AlgoSpec", "DistanceInfo", "EnvSpec",
    "algo_from_class", "check_supported", "gcg_of_record", "load_entry_points", "make_env",
    "register",
]  # fmt: skip


@dataclass(frozen=True)
class AlgoSpec:
    """One algorithm of the benchmark.

    :param name: the name on the command line.
    :param cls: ``"module:Class"`` of the SB3-style algorithm.
    :param fixed: constructor arguments that define it (not tunable per env).
    :param actions: the action kinds it supports, ``"discrete"`` and/or ``"continuous"``.
    :param collision_key_arg: name of the constructor argument that takes the env's collision
        info key (GCG learns from it), or None.
    :param description: one line for ``gcg-bench list``.
    :param hyperparams: path of its YAML (rl-baselines3-zoo's format); None:
        ``gcg_bench/hyperparams/<name>.yml``.
    """

    name: str
    cls: str
    fixed: dict[str, Any]
    actions: frozenset[str]
    collision_key_arg: str | None = None
    description: str = ""
    hyperparams: str | None = None

    def load_class(self) -> type:
        module, _, name = self.cls.partition(":")
        return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class EnvSpec:
    """One env of the benchmark.

    :param env_id: the benchmark's name of the env (the Gymnasium id unless ``gym_id`` is set).
    :param module: the module whose import registers the id.
    :param actions: ``"discrete"``, ``"continuous"`` (steering) or ``"speed"`` (continuous
        steering and speed).
    :param collision_key: info key of the collision flag.
    :param speed_key: info key of the speed [m/s] at a collision.
    :param make_kwargs: extra ``gym.make`` arguments (e.g. highway-env's config).
    :param wrappers: applied in order after ``gym.make``.
    :param gym_id: the Gymnasium id when the benchmark name differs (a config variant).
    """

    env_id: str
    module: str
    actions: str
    collision_key: str = "collision"
    speed_key: str = "collision_speed"
    make_kwargs: dict[str, Any] = field(default_factory=dict)
    wrappers: tuple[Callable[[gym.Env], gym.Env], ...] = ()
    gym_id: str | None = None


class DistanceInfo(gym.Wrapper):
    """Adds ``info["distance"]``, metres driven this episode, from ``info["speed"]`` [m/s].

    For highway-env, whose info has the speed but not the distance: each step lasts
    ``1 / config["policy_frequency"]`` seconds.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        config = env.unwrapped.config  # type: ignore[attr-defined]  # highway-env's AbstractEnv
        self.dt = 1.0 / float(config["policy_frequency"])  # [s]
        self.distance = 0.0  # [m]

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.distance = 0.0
        return obs, {**info, "distance": 0.0}

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.distance += abs(float(info["speed"])) * self.dt
        return obs, reward, terminated, truncated, {**info, "distance": self.distance}


_GCG = "gcg_agent:GCG"
_REFERENCE = "gcg_bench.reference:ReferenceAgent"
_ALL = frozenset({"discrete", "continuous", "speed"})
_SPEED = frozenset({"speed"})

ALGOS: dict[str, AlgoSpec] = {
    spec.name: spec
    for spec in (
        AlgoSpec("gcg", _GCG, {"preset": "collision"}, _ALL, "collision_key",
                 "GCG, collision preset (H = 16, no bootstrap): the paper's approach"),
        AlgoSpec("gcg-double-q", _GCG, {"preset": "double_q"}, _ALL, "collision_key",
                 "GCG, double_q preset (H = 1, value, target net): double Q-learning"),
        AlgoSpec("gcg-nstep", _GCG, {"preset": "nstep_double_q"}, _ALL, "collision_key",
                 "GCG, nstep_double_q preset (N = 5): 5-step double Q-learning"),
        AlgoSpec("gcg-uncertain", _GCG, {"preset": "collision", "risk_const": 0.0}, _SPEED,
                 "collision_key", "GCG with a bootstrap ensemble + MC dropout, risk-averse "
                 "(lambda_STD > 0) speed-dependent cost (Kahn et al. 2017)"),
        AlgoSpec("gcg-const", _GCG, {"preset": "collision", "risk_lambda": 0.0}, _SPEED,
                 "collision_key", "as gcg-uncertain with a constant margin lambda_CONST "
                 "instead of the spread (the seed paper's ablation)"),
        AlgoSpec("gcg-speed", _GCG, {"preset": "collision", "risk_lambda": 0.0,
                 "risk_const": 0.0}, _SPEED, "collision_key",
                 "as gcg-uncertain with lambda_STD = 0: the same speed-dependent cost, no risk"),
        AlgoSpec("dqn", "stable_baselines3:DQN", {}, frozenset({"discrete"}), None,
                 "SB3 DQN (double Q off, 1-step)"),
        AlgoSpec("dqn-nstep", "stable_baselines3:DQN", {"n_steps": 5}, frozenset({"discrete"}),
                 None, "SB3 DQN with 5-step returns"),
        AlgoSpec("qrdqn", "sb3_contrib:QRDQN", {}, frozenset({"discrete"}), None,
                 "sb3-contrib QR-DQN (distributional DQN, 200 quantiles)"),
        AlgoSpec("ppo", "stable_baselines3:PPO", {}, _ALL, None, "SB3 PPO"),
        AlgoSpec("random", _REFERENCE, {}, _ALL, None,
                 "uniformly random actions (a reference line; learns nothing)"),
        AlgoSpec("scripted", _REFERENCE, {}, _ALL, None, "steers towards the most open image "
                 "column (gcg_envs.scripted; a reference line, learns nothing)"),
        AlgoSpec("sac", "stable_baselines3:SAC", {}, frozenset({"continuous", "speed"}), None,
                 "SB3 SAC"),
    )
}  # fmt: skip
#: The algorithms that come with gcg-bench (a registered one may not take their names).
BUILTIN_ALGOS = frozenset(ALGOS)
#: The entry point group through which a package adds its algorithms.
ENTRY_POINT_GROUP = "gcg_bench.algorithms"
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def register(spec: AlgoSpec) -> AlgoSpec:
    """Add ``spec`` to :data:`ALGOS` (again is fine; another spec under a taken name is not).

    :raises ValueError: a name that is taken or not a file name (letters, digits, ``_.-``), or
        action kinds other than ``discrete``, ``continuous`` and ``speed``.
    """
    if not isinstance(spec, AlgoSpec):
        raise TypeError(f"register() takes an AlgoSpec, got {type(spec).__name__}")
    if not _NAME.fullmatch(spec.name):
        raise ValueError(
            f"algorithm name {spec.name!r} is not allowed: letters, digits, '_', '.' and '-' "
            f"(it names the results' folder)"
        )
    known = ALGOS.get(spec.name)
    if known is not None and known != spec:
        raise ValueError(
            f"algorithm name {spec.name!r} is taken ({known.cls}): choose another name for "
            f"{spec.cls}"
        )
    if not spec.actions or not spec.actions <= _ALL:
        raise ValueError(
            f"{spec.name}: actions {sorted(spec.actions)} must be some of {sorted(_ALL)}"
        )
    ALGOS[spec.name] = spec
    return spec


def algo_from_class(target: str, hyperparams: str | None) -> AlgoSpec:
    """The spec of ``module:Class`` named on the command line: named ``Class``, for every action
    kind (a pair the class cannot take is refused when gcg-bench builds it, before any run).

    :param hyperparams: its YAML (``--conf-file``), in rl-baselines3-zoo's format.
    :raises ValueError: not ``module:Class``, a class that cannot be imported, or no YAML.
    """
    module, _, name = target.partition(":")
    if not module or not name.isidentifier():
        raise ValueError(f"{target!r} is not module:Class (e.g. my_package.algo:MyPPO)")
    spec = AlgoSpec(name, target, {}, _ALL, description=f"{target} (from the command line)",
                    hyperparams=hyperparams)  # fmt: skip
    try:
        spec.load_class()
    except (ImportError, AttributeError) as error:
        raise ValueError(f"{target}: cannot import it: {error}") from None
    if hyperparams is None:
        raise ValueError(
            f"{target}: its hyperparameters need --conf-file PATH (a YAML in "
            f"rl-baselines3-zoo's format: one section per env id with policy and n_timesteps)"
        )
    return spec


def load_entry_points() -> list[AlgoSpec]:
    """Register every algorithm of the entry point group ``gcg_bench.algorithms``.

    :raises ValueError: an entry that does not load, is not an AlgoSpec (or a callable returning
        one), or whose spec has another name than the entry; the message names the entry.
    """
    added = []
    for entry in metadata.entry_points(group=ENTRY_POINT_GROUP):
        where = f"entry point {entry.name} = {entry.value} (group {ENTRY_POINT_GROUP})"
        try:
            found = entry.load()
            spec = found if isinstance(found, AlgoSpec) else found()
        except Exception as error:  # a broken plugin: say which, whatever it raised
            raise ValueError(f"{where}: {type(error).__name__}: {error}") from error
        if not isinstance(spec, AlgoSpec) or spec.name != entry.name:
            raise ValueError(f"{where}: expected an AlgoSpec named {entry.name!r}, got {spec!r}")
        added.append(register(spec))
    return added


ENVS: dict[str, EnvSpec] = {
    spec.env_id: spec
    for spec in (
        EnvSpec("GCGHallwayDiscrete-v0", "gcg_envs", "discrete"),
        EnvSpec("GCGHallway-v0", "gcg_envs", "continuous"),
        EnvSpec("GCGHallwayEmpty-v0", "gcg_envs", "continuous"),
        EnvSpec(
            "GCGHallway-v0-speed",
            "gcg_envs",
            "speed",
            make_kwargs={"config": {"action": {"type": "continuous", "speed_range": [0.5, 4.0]}}},
            gym_id="GCGHallway-v0",
        ),
        EnvSpec("GCGHallway3D-v0", "gcg_envs", "continuous"),
        EnvSpec("GCGForest3D-v0", "gcg_envs", "speed"),  # yaw rate and forward speed
        EnvSpec(
            "highway-fast-v0",
            "highway_env",
            "discrete",
            collision_key="crashed",
            speed_key="speed",
            make_kwargs={
                "config": {
                    "observation": {
                        "type": "GrayscaleObservation",
                        "observation_shape": (64, 36),
                        "stack_size": 4,
                        "weights": [0.2989, 0.5870, 0.1140],
                        "scaling": 1.75,
                    }
                }
            },
            wrappers=(DistanceInfo,),
        ),
    )
}


def check_supported(algos: list[str], envs: list[str]) -> None:
    """Raise ``ValueError`` before any run starts for an unknown name or an unsupported pair."""
    for name in algos:
        if name not in ALGOS:
            raise ValueError(f"algorithm {name!r} is not known: choose from {sorted(ALGOS)}")
    for env_id in envs:
        if env_id not in ENVS:
            raise ValueError(f"env {env_id!r} is not known: choose from {sorted(ENVS)}")
    bad = [(a, e) for a in algos for e in envs if ENVS[e].actions not in ALGOS[a].actions]
    if bad:
        lines = []
        for algo, env_id in bad:
            ok = sorted(e for e, spec in ENVS.items() if spec.actions in ALGOS[algo].actions)
            lines.append(
                f"{algo} cannot run on {env_id} ({ENVS[env_id].actions} actions; {algo} "
                f"supports {'/'.join(sorted(ALGOS[algo].actions))} actions, envs: {ok})"
            )
        raise ValueError("; ".join(lines))


def gcg_of_record(env_id: str) -> str:
    """The GCG that represents an env in the tables of record and its pretrained agent:
    gcg-uncertain on the forest (the uncertainty paper's agent), gcg elsewhere."""
    return "gcg-uncertain" if env_id == "GCGForest3D-v0" else "gcg"


def make_env(env_id: str, max_episode_steps: int | None = None, **extra: Any) -> gym.Env:
    """``gym.make`` of a benchmark env with its settings and wrappers.

    :param max_episode_steps: overrides the id's step cap (evaluation uses 1000).
    :param extra: more ``gym.make`` arguments, over the env's own (e.g. ``render_mode``).
    """
    spec = ENVS[env_id]
    importlib.import_module(spec.module)
    kwargs: dict[str, Any] = {**spec.make_kwargs, **extra}
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    env = gym.make(spec.gym_id or env_id, **kwargs)
    for wrapper in spec.wrappers:
        env = wrapper(env)
    if spec.actions == "discrete" and not isinstance(env.action_space, spaces.Discrete):
        raise TypeError(f"{env_id} was registered as discrete but has {env.action_space}")
    return env
