"""Refusing bad hyperparameters before any run starts: :func:`check_build` builds an algorithm
the way a run does, on its env but without its optimizer or a full replay buffer, and checks
every value against the constructor's annotations, so that a bad value is refused in one line
with the algorithm's own message (GCG's name the key, the value and what is allowed).
"""

from __future__ import annotations

import collections.abc
import random
import types
import typing
from typing import Any

import numpy as np

from gcg_bench.hyperparams import constructor_kwargs
from gcg_bench.registry import ALGOS, make_env

__all__ = ["check_build"]


#: [transitions] the replay buffer :func:`check_build` allocates instead of ``buffer_size``.
_CHECK_BUFFER_SIZE = 64


class _UnbuiltOptimizer:
    """Stands in for the optimizer while :func:`check_build` builds a model only to check its
    arguments: the first torch optimizer of a process imports ``torch._dynamo``, seconds of CPU
    that the pool's workers have spent already (their preload) and gcg-bench's process never
    needs."""

    def __init__(self, params: Any, lr: float = 0.0, **kwargs: Any) -> None:
        self.param_groups = [{"params": list(params), "lr": lr, **kwargs}]


def _matches(value: Any, hint: Any) -> bool:
    """Whether ``value`` (as YAML gives it: lists for tuples) fits the annotation ``hint``;
    annotations it cannot read (type variables, forward references) accept anything."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, arg) for arg in args)
    if origin is typing.Literal:
        return value in args
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if origin is tuple:
        if not isinstance(value, (tuple, list)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_matches(item, args[0]) for item in value)
        return not args or (
            len(value) == len(args) and all(map(_matches, value, args))  # type: ignore[arg-type]
        )
    if origin in (list, collections.abc.Sequence):
        return isinstance(value, (list, tuple)) and (
            not args or all(_matches(item, args[0]) for item in value)
        )
    if origin in (dict, collections.abc.Mapping):
        return isinstance(value, dict)
    if origin is collections.abc.Callable:
        return callable(value)
    if origin is type:
        return isinstance(value, type)
    return not isinstance(hint, type) or isinstance(value, hint)


def _describe(hint: Any, article: bool = True) -> str:
    """``hint`` in words: ``int | tuple[int, str]`` -> "an integer or a list [integer, string]"."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(dict.fromkeys(_describe(arg, article) for arg in args))
    if hint is type(None):
        return "null"
    if hint is bool:
        return "true or false"
    if hint is int:
        return "an integer" if article else "integer"
    words = {float: "number", str: "string"}
    if hint in words:
        inner = words[hint]
    elif origin is tuple and args and args[-1] is not Ellipsis:
        inner = f"list [{', '.join(_describe(arg, False) for arg in args)}]"
    elif origin in (tuple, list, collections.abc.Sequence) and args:
        inner = f"list of {_describe(args[0], False)}"
    elif origin in (dict, collections.abc.Mapping):
        inner = "mapping"
    elif origin is collections.abc.Callable:
        inner = "callable"
    elif origin is typing.Literal:
        return " or ".join(map(repr, args))
    else:
        inner = getattr(hint, "__name__", str(hint))
    return f"a {inner}" if article else inner


def _hint(init: Any, key: str) -> Any:
    """The annotation of ``init``'s parameter ``key``, resolved alone: resolving all at once
    fails on any that does not resolve (SB3's ``GymEnv`` holds a forward reference to
    ``"VecEnv"`` that resolves only where ``VecEnv`` is imported). ``Any`` if it does not."""
    annotations = getattr(init, "__annotations__", {})
    if key not in annotations:
        return Any

    def one() -> None: ...

    one.__annotations__ = {key: annotations[key]}
    try:
        return typing.get_type_hints(one, globalns=getattr(init, "__globals__", None))[key]
    except Exception:  # unresolvable: the build alone checks this value
        return Any


def _wrong_type(cls: type, kwargs: dict[str, Any]) -> str | None:
    """The first argument whose value does not fit ``cls``'s annotation, in one line, or None."""
    for key, value in kwargs.items():
        hint = _hint(cls.__init__, key)  # type: ignore[misc]
        if not _matches(value, hint):
            return f"{key} = {value!r} is not allowed: must be {_describe(hint)}"
    return None


def _build_to_check(cls: Any, vec_env: Any, kwargs: dict[str, Any], stand_in: bool) -> None:
    model = cls(env=vec_env, device="cpu", verbose=0, _init_setup_model=False, **kwargs)
    if isinstance(getattr(model, "buffer_size", None), int):
        model.buffer_size = min(model.buffer_size, _CHECK_BUFFER_SIZE)
    if stand_in:
        model.policy_kwargs = {"optimizer_class": _UnbuiltOptimizer, **model.policy_kwargs}
    model._setup_model()


def check_build(algo: str, env_id: str, hyperparams: dict[str, Any]) -> None:
    """Build ``algo`` with the merged ``hyperparams`` on ``env_id`` as a run does (the
    constructor's checks, then ``_setup_model``: policy, planner, replay buffer, schedules), with
    a replay buffer of at most ``_CHECK_BUFFER_SIZE`` transitions and no optimizer; then check
    every value against the constructor's annotations, since SB3 reads some only in ``learn``.
    Builds with one torch thread; leaves the thread count and the global random streams as they
    were.

    :raises ValueError: ``"<algo> on <env_id>: <message>"``: the algorithm's own message where it
        raises a ``ValueError`` (GCG's name the key, the value and what is allowed), else the key
        and value that do not fit the annotation, else the error's type and text.
    """
    import torch as th

    streams = random.getstate(), np.random.get_state(), th.get_rng_state()
    from stable_baselines3.common.env_util import make_vec_env

    cls: Any = ALGOS[algo].load_class()
    kwargs = constructor_kwargs(algo, env_id, hyperparams)
    wrong = _wrong_type(cls, kwargs)
    threads = th.get_num_threads()
    th.set_num_threads(1)  # tiny convolutions (SB3's NatureCNN sizes itself): threads only cost
    vec_env = None
    try:
        n_envs = int(hyperparams.get("n_envs", 1))
        vec_env = make_vec_env(lambda: make_env(env_id), n_envs=n_envs)  # e.g. no highway-env
        try:
            _build_to_check(cls, vec_env, kwargs, stand_in=True)
        except Exception as error:
            text = str(error)
            if "optimizer_class" not in text and _UnbuiltOptimizer.__name__ not in text:
                raise
            _build_to_check(cls, vec_env, kwargs, stand_in=False)  # a policy it does not fit
    except ValueError as error:
        raise ValueError(f"{algo} on {env_id}: {_one_line(error)}") from None
    except Exception as error:
        message = wrong or f"{type(error).__name__}: {_one_line(error)}"
        raise ValueError(f"{algo} on {env_id}: {message}") from None
    finally:
        if vec_env is not None:
            vec_env.close()
        th.set_num_threads(threads)
        random.setstate(streams[0])
        np.random.set_state(streams[1])
        th.set_rng_state(streams[2])
    if wrong:
        raise ValueError(f"{algo} on {env_id}: {wrong}")


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__
