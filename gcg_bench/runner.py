"""One gcg-bench run: train an algorithm on an env with one seed, evaluating and checkpointing.

:func:`run_task` is what every backend executes (in a pool process or a Ray task). It trains for
``steps`` env steps, evaluates the deterministic policy every ``eval_every`` steps (the same code
for every algorithm: :class:`_Recorder`), records every collision during training with its
speed, checkpoints (model, replay buffer, curve so far) every ``checkpoint_every`` steps, and
finally writes the result file atomically. Started again, it skips a finished run and resumes an
interrupted one from its checkpoint. The final model is saved next to the result as
``seed_<n>.zip`` (``Algo.load`` it to inspect the trained policy). With ``keep_checkpoint`` the
last checkpoint stays too, and the same run asked for more ``steps`` continues from it.

One writer per run: :func:`run_task` holds the run's lock file (:func:`gcg_bench.results.hold_run`)
from reading its status to removing its checkpoint, so a second process that gets the same run
while the first trains it returns ``status: "held"`` naming the holder instead of training it too.

Evaluation: ``eval_episodes`` episodes run side by side, one env each (``make_env`` with the
step cap ``eval_max_steps``), and the deterministic policy acts on all their observations in one
``predict`` call per step (:func:`gcg_envs.evaluation.evaluate_distance_batched`); episode ``i``
resets with seed ``eval_seed + i``, ``eval_seed = 10_000 + 100 * seed`` unless given. It reads
and reseeds only the eval envs, never the global numpy/torch random streams that training draws
from, so evaluating does not change the training run.
"""

from __future__ import annotations

import datetime as dt
import json
import platform
import shutil
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from gcg_bench.hyperparams import constructor_kwargs
from gcg_bench.registry import ALGOS, ENVS, AlgoSpec, make_env, register
from gcg_bench.results import (
    SCHEMA,
    CorruptResultError,
    RunHeldError,
    atomic_write_json,
    checkpoint_dir,
    hold_run,
    load_result,
    lock_path,
    machine,
    replace_dir,
    result_path,
)

__all__ = ["RunTask", "identity_of", "run_task", "task_status"]

_PACKAGES = ("gcg-nav", "numpy", "torch", "stable-baselines3", "gymnasium", "pymunk", "numba")


@dataclass(frozen=True)
class RunTask:
    """Everything one run needs; picklable, so any backend can ship it.

    :param eval_seed: episode ``i`` of every evaluation resets with ``eval_seed + i`` (default:
        ``10_000 + 100 * seed``, the seeds of the learning curves recorded before gcg-bench), so
        all evaluation points of a run see the same layouts.
    :param keep_checkpoint: keep the last checkpoint (model and replay buffer) next to the
        result, so that the same run with a larger ``steps`` continues it (not part of the
        run's identity).
    :param algo_spec: the spec of an algorithm that does not come with gcg-bench (an entry point
        or ``module:Class``), registered by the worker that runs the task.
    """

    algo: str
    env: str
    seed: int
    steps: int
    out: str
    hyperparams: dict[str, Any]
    eval_every: int = 5000
    eval_episodes: int = 10
    eval_max_steps: int = 1000
    checkpoint_every: int = 5000
    threads: int = 1
    command: str = ""
    eval_seed: int | None = field(default=None)
    keep_checkpoint: bool = False
    algo_spec: AlgoSpec | None = None

    @property
    def name(self) -> str:
        return f"{self.algo} on {self.env}, seed {self.seed}"

    @property
    def settings(self) -> dict[str, Any]:
        """What makes two runs comparable (the result of one can stand in for the other)."""
        return {
            "eval_every": self.eval_every,
            "eval_episodes": self.eval_episodes,
            "eval_max_steps": self.eval_max_steps,
            "eval_seed": self._eval_seed,
            "threads": self.threads,
        }

    @property
    def _eval_seed(self) -> int:
        return 10_000 + 100 * self.seed if self.eval_seed is None else self.eval_seed

    @property
    def lock(self) -> Path:
        """The run's lock file, held while a process trains it."""
        return lock_path(Path(self.out), self.env, self.algo, self.seed)


def identity_of(task: RunTask) -> dict[str, Any]:
    """The JSON-normalised fields a finished result must match for the task to be skipped."""
    return json.loads(
        json.dumps({"steps": task.steps, "hyperparams": task.hyperparams, **task.settings})
    )


def _identity_of_result(result: dict[str, Any]) -> dict[str, Any]:
    return {"steps": result["steps"], "hyperparams": result["hyperparams"], **result["settings"]}


def _continues(found: dict[str, Any], task: RunTask) -> bool:
    """Whether a run of identity ``found`` is this task with fewer steps."""
    wanted = identity_of(task)
    same = {k: v for k, v in found.items() if k != "steps"} == {
        k: v for k, v in wanted.items() if k != "steps"
    }
    return same and found["steps"] < wanted["steps"]


def _mismatch(
    path: Path, found: dict[str, Any], task: RunTask, hint: str = ""
) -> CorruptResultError:
    """The error for a file made with other settings, naming only the settings that differ."""
    wanted = identity_of(task)
    flat_found = {**found.get("hyperparams", {}), **found}
    flat_wanted = {**wanted["hyperparams"], **wanted}
    keys = sorted(k for k in {*flat_found, *flat_wanted} - {"hyperparams"}
                  if flat_found.get(k) != flat_wanted.get(k))  # fmt: skip
    diff = ", ".join(f"{k}: {flat_found.get(k)!r} there, {flat_wanted.get(k)!r} now" for k in keys)
    return CorruptResultError(
        f"{path} was made with other settings ({diff}): use another --out or delete it{hint}"
    )


def task_status(task: RunTask) -> str:
    """``"complete"``, ``"resume"`` (a checkpoint of this run, or of it with fewer steps, exists)
    or ``"new"``.

    A finished run with fewer steps resumes from its kept checkpoint (``keep_checkpoint``); an
    unfinished one from its last checkpoint, to the new ``steps``.

    :raises CorruptResultError: a bad result or checkpoint file, or a result of the same
        (env, algo, seed) made with other settings (it would be silently mixed in otherwise).
    """
    out = Path(task.out)
    path = result_path(out, task.env, task.algo, task.seed)
    ckpt = _existing_checkpoint(checkpoint_dir(out, task.env, task.algo, task.seed))
    if path.exists():
        result = load_result(path)
        found = _identity_of_result(result)
        if found == identity_of(task):
            return "complete"
        if not _continues(found, task):
            raise _mismatch(path, found, task)
        if ckpt is None:
            hint = (
                f" (to run it on to {task.steps} steps, its last checkpoint is needed: "
                "gcg-bench run --keep-checkpoint keeps it)"
            )
            raise _mismatch(path, found, task, hint)
    elif ckpt is None:
        return "new"
    state = _load_state(ckpt)
    if state["identity"] != identity_of(task) and not _continues(state["identity"], task):
        raise _mismatch(ckpt, state["identity"], task)
    return "resume"


def _existing_checkpoint(ckpt: Path) -> Path | None:
    """The checkpoint folder, or its ``.old`` copy when a replacement was interrupted."""
    old = ckpt.with_name(ckpt.name + ".old")
    if (ckpt / "state.json").exists():
        return ckpt
    return old if (old / "state.json").exists() else None


def _load_state(ckpt: Path) -> dict[str, Any]:
    path = ckpt / "state.json"
    try:
        state = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CorruptResultError(f"{path}: cannot be read as JSON ({error})") from error
    needed = ("identity", "num_timesteps", "curve", "collision_steps", "collision_speeds")
    if not isinstance(state, dict) or any(k not in state for k in needed):
        raise CorruptResultError(f"{path}: not a gcg-bench checkpoint (needs {needed})")
    if not (ckpt / "model.zip").exists():
        raise CorruptResultError(f"{ckpt}: state.json without model.zip")
    return state


def _versions(env_id: str) -> dict[str, str]:
    names = (*_PACKAGES, "highway-env") if ENVS[env_id].module == "highway_env" else _PACKAGES
    versions = {"python": platform.python_version()}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


class _Recorder:
    """Collisions during training, evaluations and checkpoints, as an SB3 callback's body."""

    def __init__(self, task: RunTask, state: dict[str, Any], progress: Any) -> None:
        self.task, self.state, self.progress = task, state, progress
        spec = ENVS[task.env]
        self.collision_key, self.speed_key = spec.collision_key, spec.speed_key
        self.eval_envs = [
            make_env(task.env, max_episode_steps=task.eval_max_steps)
            for _ in range(task.eval_episodes)
        ]
        done = state["num_timesteps"]
        self.next_eval = (done // task.eval_every + 1) * task.eval_every
        self.next_checkpoint = (done // task.checkpoint_every + 1) * task.checkpoint_every
        self.report_every = max(1, task.steps // 200)
        self.next_report = done
        self.started = time.perf_counter()
        self.wall_before = float(state.get("wall_clock_s", 0.0))

    def wall_clock(self) -> float:
        return self.wall_before + time.perf_counter() - self.started

    def on_step(self, model: Any, infos: list[dict[str, Any]]) -> None:
        steps = model.num_timesteps
        for info in infos:
            if "speed" in info:
                self.state["speed_sum"] = self.state.get("speed_sum", 0.0) + float(info["speed"])
                self.state["speed_count"] = self.state.get("speed_count", 0) + 1
            if info.get(self.collision_key):
                self.state["collision_steps"].append(steps)
                self.state["collision_speeds"].append(float(info.get(self.speed_key, np.nan)))
        if steps >= self.next_eval:
            self.evaluate(model)
            self.next_eval = (steps // self.task.eval_every + 1) * self.task.eval_every
        if steps >= self.next_checkpoint and steps < self.task.steps:
            self.checkpoint(model)
            self.next_checkpoint = (steps // self.task.checkpoint_every + 1) * (
                self.task.checkpoint_every
            )
        if self.progress is not None and steps >= self.next_report:
            self.progress.put((self.task.name, steps, self.task.steps))
            self.next_report = steps + self.report_every

    def evaluate(self, model: Any) -> None:
        """Append a curve point: the distances of the deterministic policy's episodes [m]."""
        from gcg_envs.evaluation import evaluate_distance_batched

        begin = time.perf_counter()
        distances = evaluate_distance_batched(
            self.eval_envs,
            lambda obs: model.predict(obs, deterministic=True)[0],
            seed=self.task._eval_seed,
        )
        self.state["curve"].append(
            {
                "env_steps": int(model.num_timesteps),
                "mean_distance": float(np.mean(distances)),
                "distances": distances,
                "train_collisions": len(self.state["collision_steps"]),
                "train_mean_speed": self._mean_speed_since_last_eval(),
                "wall_clock_s": self.wall_clock(),
                "eval_s": time.perf_counter() - begin,
            }
        )

    def close(self) -> None:
        for env in self.eval_envs:
            env.close()

    def _mean_speed_since_last_eval(self) -> float | None:
        """[m/s] mean ``info["speed"]`` of the training steps since the previous eval point
        (None if the env reports no speed); restarts the sums."""
        count = self.state.get("speed_count", 0)
        mean = self.state.get("speed_sum", 0.0) / count if count else None
        self.state["speed_sum"], self.state["speed_count"] = 0.0, 0
        return mean

    def checkpoint(self, model: Any) -> None:
        final = checkpoint_dir(Path(self.task.out), self.task.env, self.task.algo, self.task.seed)
        tmp = final.with_name(final.name + ".tmp")
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        model.save(tmp / "model.zip")
        if getattr(model, "replay_buffer", None) is not None:
            model.save_replay_buffer(tmp / "replay_buffer.pkl")
        state = {
            **self.state,
            "num_timesteps": int(model.num_timesteps),
            "wall_clock_s": self.wall_clock(),
        }
        atomic_write_json(tmp / "state.json", state)
        replace_dir(tmp, final)


def _build(task: RunTask, vec_env: Any, ckpt: Path | None) -> Any:
    cls: Any = ALGOS[task.algo].load_class()
    if ckpt is not None:
        model = cls.load(ckpt / "model.zip", env=vec_env, device="cpu")
        if (ckpt / "replay_buffer.pkl").exists():
            model.load_replay_buffer(ckpt / "replay_buffer.pkl")
        return model
    kwargs = constructor_kwargs(task.algo, task.env, task.hyperparams)
    return cls(env=vec_env, seed=task.seed, device="cpu", verbose=0, **kwargs)


def run_task(task: RunTask, progress: Any = None) -> dict[str, Any]:
    """Run (or resume, or skip) one task; returns ``{"name", "status", "path"}``, with status
    ``"done"``, ``"resumed"``, ``"skipped"`` or ``"held"`` (another live process trains it: the
    run is left to it; ``"error"`` names the holder).

    :param progress: an object with ``put((name, steps, total))`` (a queue), or None.
    """
    if task.algo_spec is not None:
        register(task.algo_spec)
    try:
        with hold_run(task.lock):
            return _run_held(task, progress)
    except RunHeldError as error:
        return {"name": task.name, "status": "held", "path": str(task.lock), "error": str(error)}


def _run_held(task: RunTask, progress: Any) -> dict[str, Any]:
    """:func:`run_task`'s body, run while this process holds the run's lock."""
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    status = task_status(task)
    out = Path(task.out)
    path = result_path(out, task.env, task.algo, task.seed)
    if status == "complete":
        return {"name": task.name, "status": "skipped", "path": str(path)}
    th.set_num_threads(task.threads)
    ckpt = _existing_checkpoint(checkpoint_dir(out, task.env, task.algo, task.seed))
    if ckpt is not None:
        state = _load_state(ckpt)
        if state["identity"]["steps"] < task.steps:  # a run with fewer steps goes on as this one
            state["continued_from_steps"] = state["identity"]["steps"]
            state["identity"] = identity_of(task)
    else:
        state = {
            "identity": identity_of(task),
            "num_timesteps": 0,
            "wall_clock_s": 0.0,
            "curve": [],
            "collision_steps": [],
            "collision_speeds": [],
        }
    vec_env = make_vec_env(
        lambda: make_env(task.env), n_envs=int(task.hyperparams.get("n_envs", 1)), seed=task.seed
    )
    model = _build(task, vec_env, ckpt)
    if ckpt is not None and model.num_timesteps != state["num_timesteps"]:
        raise CorruptResultError(
            f"{ckpt}: model.zip is at {model.num_timesteps} steps, state.json at "
            f"{state['num_timesteps']}"
        )
    recorder = _Recorder(task, state, progress)

    class Callback(BaseCallback):
        def _on_step(self) -> bool:
            recorder.on_step(self.model, self.locals["infos"])
            return True

    model.learn(
        task.steps - state["num_timesteps"], callback=Callback(), reset_num_timesteps=ckpt is None
    )
    if not state["curve"] or state["curve"][-1]["env_steps"] < model.num_timesteps:
        recorder.evaluate(model)
    if task.keep_checkpoint:
        recorder.checkpoint(model)
    result = {
        "schema": SCHEMA,
        "status": "complete",
        "algo": task.algo,
        "env": task.env,
        "seed": task.seed,
        "steps": task.steps,
        "hyperparams": task.hyperparams,
        "settings": task.settings,
        "versions": _versions(task.env),
        "machine": machine(),
        "date": dt.date.today().isoformat(),
        "command": task.command,
        "resumed": ckpt is not None,
        "continued_from_steps": state.get("continued_from_steps"),
        "wall_clock_s": recorder.wall_clock(),
        "curve": state["curve"],
        "train_collisions": len(state["collision_steps"]),
        "collision_steps": state["collision_steps"],
        "collision_speeds": state["collision_speeds"],
    }
    model.save(path.with_suffix(".zip"))  # the final weights, next to the result (no buffer)
    atomic_write_json(path, json.loads(json.dumps(result)))
    final_ckpt = checkpoint_dir(out, task.env, task.algo, task.seed)
    leftovers = [final_ckpt.with_name(final_ckpt.name + ".old")]
    if not task.keep_checkpoint:
        leftovers.append(final_ckpt)
    for leftover in leftovers:
        if leftover.exists():
            shutil.rmtree(leftover)
    vec_env.close()
    recorder.close()
    if progress is not None:
        progress.put((task.name, task.steps, task.steps))
    return {"name": task.name, "status": "resumed" if ckpt else "done", "path": str(path)}
