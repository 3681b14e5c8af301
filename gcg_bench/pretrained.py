"""Pretrained agents by env id, read without unpickling.

A pretrained agent is two files in ``gcg_bench/pretrained/`` (package data, so they come with
``pip install``): ``<algo>_<env>.pt``, the weights and the plain constructor settings, read with
``torch.load(weights_only=True)`` (tensors, strings, numbers, lists and dicts only: unlike an SB3
zip's pickled fields, the file cannot run code), and ``<algo>_<env>.json``, the gcg-bench result
of the run it comes from (its curve, seeds, command and machine)::

    from gcg_bench import pretrained

    model = pretrained.load("GCGHallway3D-v0")  # the GCG of seed 10 of GCG-Nav 50k
    action, _ = model.predict(obs, deterministic=True)

The weights are stored in float16 where the agent drives its run's evaluation episodes exactly
as with float32 (else in float32), each tensor once, without the copies that only training
reads (target nets; GCG's online model where deterministic plans use its running average,
which is stored in its place): :func:`load` builds the algorithm from the settings and fills
those copies from the stored ones. :func:`export` evaluates the stored agent on its run's
evaluation episodes and keeps the distances in the record (``record(...)["pretrained"]``); a
test checks that the packaged agent repeats them exactly. (They can differ from the run's last
curve point: an off-policy run takes one more gradient step after its last evaluation, before
its model is saved.)
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path
from typing import Any

import torch as th

from gcg_bench.hyperparams import constructor_kwargs
from gcg_bench.registry import ALGOS, ENVS, gcg_of_record, make_env

__all__ = [
    "PRETRAINED_DIR", "available", "default_algo", "evaluate", "export", "load", "read", "record",
]  # fmt: skip

#: The package folder of the pretrained agents.
PRETRAINED_DIR = Path(__file__).parent / "pretrained"
#: Written into each file; :func:`load` refuses another.
FORMAT = "gcg-nav pretrained agent, version 1"
#: SB3's name of a target net: the module ``<name>_target`` is a training-only copy of ``<name>``
#: (``q_net_target``, ``critic_target``, sb3-contrib's ``quantile_net_target``, GCG's
#: ``model_target``). For GCG with a running average (``model_average``) the online ``model`` is
#: rebuilt from the average, which is what deterministic plans use.
_TARGET = "_target"
_AVERAGE, _ONLINE = "model_average.", "model."


def _copy_source(key: str) -> str | None:
    """The state-dict key that the training-only copy ``key`` is filled from, or None."""
    module, dot, rest = key.partition(".")
    if module.endswith(_TARGET):
        return module.removesuffix(_TARGET) + dot + rest
    if key.startswith(_ONLINE):
        return _AVERAGE + key.removeprefix(_ONLINE)
    return None


def default_algo(env_id: str) -> str:
    """The algorithm :func:`load` picks for ``env_id`` when none is named."""
    return gcg_of_record(env_id)


def _path(algo: str, env_id: str, suffix: str, folder: Path | None = None) -> Path:
    return (PRETRAINED_DIR if folder is None else folder) / f"{algo}_{env_id}{suffix}"


def available() -> list[tuple[str, str]]:
    """The (algo, env id) pairs that have a pretrained agent, sorted."""
    pairs = []
    for path in sorted(PRETRAINED_DIR.glob("*.pt")):
        algo, _, env_id = path.stem.partition("_")
        pairs.append((algo, env_id))
    return pairs


def _stored_weights(
    state: dict[str, th.Tensor], dtype: th.dtype
) -> tuple[dict[str, th.Tensor], dict[str, str]]:
    """``state`` without the training-only copies, floats as ``dtype``, each tensor once: returns
    the weights and the aliases (a key whose tensor is another key's, as SB3's PPO lists its
    shared CNN under three names) -> that key."""
    has_average = any(key.startswith(_AVERAGE) for key in state)
    kept: dict[str, th.Tensor] = {}
    aliases: dict[str, str] = {}
    first: dict[tuple[int, tuple[int, ...], tuple[int, ...]], str] = {}
    for key, value in state.items():
        source = _copy_source(key)
        if source is not None and (has_average or not key.startswith(_ONLINE)):
            continue
        same = (value.data_ptr(), tuple(value.shape), tuple(value.stride()))
        if value.numel() and same in first:
            aliases[key] = first[same]
            continue
        first[same] = key
        kept[key] = value.to(dtype) if value.is_floating_point() else value
    return kept, aliases


def _full_weights(stored: dict[str, th.Tensor], aliases: dict[str, str],
                  wanted: dict[str, th.Tensor]) -> dict[str, Any]:  # fmt: skip
    """The state dict ``wanted`` (a fresh model's) filled from ``stored``, in its dtypes: an
    alias from its key, a training-only copy from what it copies (a target net from the online
    net, GCG's online model from its average, and so a GCG target from the average too)."""
    full = {}
    for key, like in wanted.items():
        source = aliases.get(key, key)
        while source not in stored:
            copied = _copy_source(source)
            if copied is None:
                raise ValueError(f"the pretrained weights have no {key!r} (nor {source!r})")
            source = copied
        full[key] = stored[source].to(like.dtype)
    return full


def export(result_json: Path, folder: Path = PRETRAINED_DIR) -> Path:
    """Write the pretrained files of a finished gcg-bench run: ``result_json`` and the model zip
    beside it (``seed_<n>.zip``). Returns the ``.pt`` path.

    :raises FileNotFoundError: the zip is missing (runs keep it beside their result).
    """
    result = json.loads(Path(result_json).read_text())
    algo, env_id = result["algo"], result["env"]
    zip_path = Path(result_json).with_suffix(".zip")
    if not zip_path.is_file():
        raise FileNotFoundError(f"{zip_path}: the model of {result_json} is missing")
    cls: Any = ALGOS[algo].load_class()
    state = cls.load(zip_path, device="cpu").policy.state_dict()
    folder.mkdir(parents=True, exist_ok=True)
    path = _path(algo, env_id, ".pt", folder)
    found: dict[str, list[float]] = {}
    for dtype in (th.float32, th.float16):  # float16 where it drives exactly as float32
        weights, aliases = _stored_weights(state, dtype)
        data = {
            "format": FORMAT,
            "algo": algo,
            "env": env_id,
            "class": ALGOS[algo].cls,
            "kwargs": constructor_kwargs(algo, env_id, result["hyperparams"]),
            "weights": weights,
            "aliases": aliases,
        }
        th.save(data, path.with_suffix(f".{dtype}.tmp"))
        agent = load(env_id, path=path.with_suffix(f".{dtype}.tmp"))
        found[str(dtype)] = evaluate(agent, env_id, result["settings"])
    keep = th.float16 if found[str(th.float16)] == found[str(th.float32)] else th.float32
    path.with_suffix(f".{keep}.tmp").replace(path)
    for leftover in path.parent.glob(f"{path.stem}.torch.*.tmp"):
        leftover.unlink()
    distances = found[str(keep)]
    result["pretrained"] = {
        "file": path.name,
        "weights_dtype": str(keep).removeprefix("torch."),
        "mean_distance": sum(distances) / len(distances),
        "distances": distances,
    }
    _path(algo, env_id, ".json", folder).write_text(json.dumps(result, indent=1) + "\n")
    return path


def evaluate(model: Any, env_id: str, settings: dict[str, Any]) -> list[float]:
    """Distances [m] of ``model``'s deterministic episodes on a run's evaluation episodes
    (``settings``: a result's ``eval_episodes``, ``eval_max_steps`` and ``eval_seed``)."""
    from gcg_envs.evaluation import evaluate_distance_batched

    envs = [
        make_env(env_id, max_episode_steps=int(settings["eval_max_steps"]))
        for _ in range(int(settings["eval_episodes"]))
    ]
    try:
        return evaluate_distance_batched(
            envs, lambda obs: model.predict(obs, deterministic=True)[0], int(settings["eval_seed"])
        )
    finally:
        for env in envs:
            env.close()


def record(env_id: str, algo: str | None = None) -> dict[str, Any]:
    """The gcg-bench result of the run that the pretrained agent comes from."""
    algo = default_algo(env_id) if algo is None else algo
    path = _path(algo, env_id, ".json")
    _check_exists(path, algo, env_id)
    return json.loads(path.read_text())


def _check_exists(path: Path, algo: str, env_id: str) -> None:
    if not path.is_file():
        have = ", ".join(f"{a} on {e}" for a, e in available()) or "none"
        raise ValueError(f"no pretrained {algo} for {env_id!r}; available: {have}")


def read(path: Path) -> dict[str, Any]:
    """The checked contents of a pretrained agent's ``.pt`` file (``algo``, ``env``, ``class``,
    ``kwargs``, ``weights``), read with ``torch.load(weights_only=True)``.

    :raises FileNotFoundError: no file at ``path``.
    :raises ValueError: not a file written by :func:`export`.
    """
    if not Path(path).is_file():
        raise FileNotFoundError(f"no pretrained agent at {path}")
    data = th.load(path, weights_only=True, map_location="cpu")
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: not a gcg-nav pretrained agent ({FORMAT!r})")
    return data


def load(env_id: str, algo: str | None = None, env: Any = None, path: Path | None = None,
         device: str = "cpu") -> Any:  # fmt: skip
    """The pretrained agent of ``env_id``, ready to ``predict`` (or to ``learn`` on).

    :param env_id: a gcg-bench env id (``gcg_bench.registry.ENVS``).
    :param algo: the algorithm (default: :func:`default_algo`).
    :param env: the env to attach (default: the benchmark's ``make_env(env_id)``).
    :param path: a ``.pt`` file written by :func:`export` instead of the packaged one.
    """
    if path is None:
        if env_id not in ENVS:
            raise ValueError(f"env {env_id!r} is not known: choose from {sorted(ENVS)}")
        algo = default_algo(env_id) if algo is None else algo
        path = _path(algo, env_id, ".pt")
        _check_exists(path, algo, env_id)
    data = read(path)
    module, _, name = str(data["class"]).partition(":")
    cls = getattr(importlib.import_module(module), name)
    env = make_env(data["env"]) if env is None else env
    model = cls(env=env, device=device, **data["kwargs"])
    weights = _full_weights(data["weights"], data.get("aliases", {}), model.policy.state_dict())
    model.policy.load_state_dict(weights)
    return model
