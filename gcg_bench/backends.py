"""Where gcg-bench runs execute: a local process pool or Ray tasks.

Both backends run :func:`gcg_bench.runner.run_task` in a fresh worker process with the same
torch thread count, so a seed gives the same result whichever ran it. Workers report progress
through a queue (``put((name, steps, total))``); the caller drains it with ``on_progress``.

Ray (``pip install "gcg-nav[ray]"``) is for users who outgrow one machine: ``address=None``
starts a local Ray instance, ``address="auto"`` or ``"ray://host:10001"`` joins a cluster. Every
node must have gcg-nav installed and see ``--out`` (the runs write their checkpoints and results
there).

Workers end with the ``gcg-bench`` process that started them, however it ends (``kill -9``, the
OOM killer, a closed terminal), so that a run is never trained on by an orphan:

- local pool: each worker watches multiprocessing's parent sentinel (a pipe end that only
  gcg-bench holds open, also through the forkserver) in a thread and exits when it closes,
  within a tenth of a second of gcg-bench (:func:`_end_with_parent`); the forkserver and the
  resource tracker then end by themselves.
- Ray: Ray ends them. A local instance (``address=None``) is started by gcg-bench with Ray's
  kernel fate-sharing (its GCS and raylet get ``PR_SET_PDEATHSIG``, or a reaper process where
  that is missing: ``ray/_private/node.py``, ``kernel_fate_share``), and a worker exits when its
  raylet does. On a cluster the driver's death ends its job, and Ray force-exits the job's
  worker processes (ray-project/ray#44214). Read in Ray's code and pull requests, not tested
  here: a Ray cluster per test is too slow.

Whatever a backend leaves, a run has one writer: :func:`gcg_bench.runner.run_task` holds the
run's lock file while it trains (:func:`gcg_bench.results.hold_run`), so a leftover worker makes
a second ``gcg-bench run`` refuse that run instead of training it alongside.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection
import os
import queue as queue_module
import threading
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from gcg_bench.runner import RunTask, run_task

__all__ = ["BACKENDS", "run_local", "run_ray"]

ProgressFn = Callable[[str, int, int], None]
DoneFn = Callable[[RunTask, dict[str, Any]], None]


def _drain(progress_queue: Any, on_progress: ProgressFn) -> None:
    while True:
        try:
            name, steps, total = progress_queue.get_nowait()
        except queue_module.Empty:
            return
        on_progress(name, steps, total)


def _failure(task: RunTask, error: BaseException) -> dict[str, Any]:
    text = "".join(traceback.format_exception(type(error), error, error.__traceback__))
    return {"name": task.name, "status": "failed", "error": text}


#: This worker process's progress queue (:func:`_init_worker`).
_progress_queue: Any = None


def _end_with_parent() -> None:
    """End this process as soon as the process that started it ends, however it ends.

    A daemon thread waits on ``multiprocessing.parent_process().sentinel``, the read end of a
    pipe whose write end only the starting process holds (through a forkserver too), and calls
    ``os._exit`` when it closes. Neither ``prctl(PR_SET_PDEATHSIG)`` nor watching
    ``os.getppid()`` would do: a forked worker's parent is the forkserver, which lives as long as
    any of its children does (each holds its "alive" pipe), so it never ends first.
    """
    parent = mp.parent_process()
    if parent is None:
        return
    if not parent.is_alive():
        os._exit(1)
    threading.Thread(
        target=_exit_when_closed, args=(parent.sentinel,), name="end-with-parent", daemon=True
    ).start()


def _exit_when_closed(sentinel: Any) -> None:
    multiprocessing.connection.wait([sentinel])
    os._exit(1)  # no cleanup: the run's last checkpoint is what a rerun resumes from


def _init_worker(progress_queue: Any) -> None:
    """Initializer of a pool worker: keep the progress queue, end with gcg-bench."""
    global _progress_queue
    _progress_queue = progress_queue
    _end_with_parent()


def _run_in_worker(task: RunTask) -> dict[str, Any]:
    return run_task(task, _progress_queue)


def _worker_context() -> mp.context.BaseContext:
    """A forkserver that imports torch, SB3, :mod:`gcg_agent` and ``torch._dynamo`` (which the
    first torch optimizer of a process imports) once, and forks every worker from it. Those imports
    take about 7 s of CPU in a fresh process on a 2-core Xeon. Spawned processes where there is no
    forkserver (Windows).

    The server starts at the first pool of this process and serves its later pools too. It has
    run nothing but those imports, so a worker gets none of the parent's state, and
    :func:`run_task` seeds and sets the torch threads itself (as SB3's ``SubprocVecEnv``, which
    also uses a forkserver on Linux).
    """
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    context = mp.get_context("forkserver")
    context.set_forkserver_preload(["gcg_bench.runner", "gcg_agent", "torch._dynamo"])
    return context


def run_local(
    tasks: list[RunTask], workers: int, on_progress: ProgressFn, on_done: DoneFn, **_: Any
) -> list[dict[str, Any]]:
    """Run ``tasks`` in a pool of ``workers`` worker processes (see :func:`_worker_context`) that
    end when this process ends (:func:`_end_with_parent`); a failed run is reported and the
    others go on."""
    context = _worker_context()
    outcomes: list[dict[str, Any]] = []
    progress_queue = context.Queue()  # no Manager: it would be one more process to outlive us
    with ProcessPoolExecutor(
        workers, mp_context=context, initializer=_init_worker, initargs=(progress_queue,)
    ) as pool:
        pending = {pool.submit(_run_in_worker, task): task for task in tasks}
        try:
            while pending:
                done, _not_done = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                _drain(progress_queue, on_progress)
                for future in done:
                    task = pending.pop(future)
                    try:
                        outcome = future.result()
                    except Exception as error:  # report it, let the other runs finish
                        outcome = _failure(task, error)
                    outcomes.append(outcome)
                    on_done(task, outcome)
        except KeyboardInterrupt:
            # Stop the running runs too (their last checkpoint stays): leaving the ``with``
            # would otherwise wait for them to finish.
            pool.shutdown(wait=False, cancel_futures=True)
            for child in mp.active_children():
                child.terminate()
            raise
    progress_queue.close()
    return outcomes


def run_ray(
    tasks: list[RunTask],
    workers: int,
    on_progress: ProgressFn,
    on_done: DoneFn,
    address: str | None = None,
) -> list[dict[str, Any]]:
    """Run ``tasks`` as Ray tasks of one CPU each (a local instance of ``workers`` CPUs when
    ``address`` is None)."""
    try:
        import ray
        from ray.util.queue import Queue
    except ImportError as error:
        raise ImportError(
            'the ray backend needs Ray: pip install "gcg-nav[ray]" (or pip install ray)'
        ) from error
    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        progress_queue = Queue()
        remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        pending = {remote.remote(task, progress_queue): task for task in tasks}
        outcomes: list[dict[str, Any]] = []
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
            _drain(progress_queue, on_progress)
            for ref in done:
                task = pending.pop(ref)
                try:
                    outcome = ray.get(ref)
                except Exception as error:  # ray.exceptions.RayTaskError wraps the cause
                    outcome = _failure(task, error)
                outcomes.append(outcome)
                on_done(task, outcome)
        return outcomes
    finally:
        if started_here:
            ray.shutdown()


BACKENDS: dict[str, Callable[..., list[dict[str, Any]]]] = {"local": run_local, "ray": run_ray}
