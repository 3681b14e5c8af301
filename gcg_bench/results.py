"""Result files of gcg-bench: one JSON per (env, algo, seed), written atomically, checked on load.

Layout under the output folder::

    <out>/<env>/<algo>/seed_<n>.json     the finished run (``status: "complete"``)
    <out>/<env>/<algo>/seed_<n>.ckpt/    the last checkpoint of an unfinished run
    <out>/<env>/<algo>/seed_<n>.lock     held while a process trains the run (:func:`hold_run`)

A file that does not parse, misses a field, or disagrees with its own path is reported with
:class:`CorruptResultError`, never used. A run has one writer at a time: the process that trains
it holds an exclusive ``flock`` on its lock file, and a second one is refused with
:class:`RunHeldError` naming the holder.

:func:`atomic_write`, :func:`atomic_write_json` and :func:`machine` are also what the measurement
scripts in the checkout's ``benchmarks/`` use to write their JSON and describe the machine.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import shutil
import socket
import sys
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, TypeVar

__all__ = [
    "SCHEMA",
    "CorruptResultError",
    "RunHeldError",
    "atomic_write",
    "atomic_write_json",
    "check_each",
    "checkpoint_dir",
    "hold_run",
    "holder_of",
    "load_result",
    "load_results",
    "lock_path",
    "machine",
    "replace_dir",
    "result_path",
]

T = TypeVar("T")
R = TypeVar("R")
SCHEMA = "gcg-bench/1"
_FIELDS: dict[str, type | tuple[type, ...]] = {
    "schema": str,
    "status": str,
    "algo": str,
    "env": str,
    "seed": int,
    "steps": int,
    "hyperparams": dict,
    "settings": dict,
    "versions": dict,
    "wall_clock_s": (int, float),
    "curve": list,
    "train_collisions": int,
    "collision_steps": list,
    "collision_speeds": list,
}
_POINT_FIELDS = ("env_steps", "mean_distance", "distances", "train_collisions", "wall_clock_s")


class CorruptResultError(ValueError):
    """A result or checkpoint file that cannot be trusted; the message names file and reason."""


class RunHeldError(RuntimeError):
    """Another live process trains this run; the message names it (pid, host) and the lock."""


def result_path(out: Path, env_id: str, algo: str, seed: int) -> Path:
    return Path(out) / env_id / algo / f"seed_{seed}.json"


def checkpoint_dir(out: Path, env_id: str, algo: str, seed: int) -> Path:
    return result_path(out, env_id, algo, seed).with_suffix(".ckpt")


def lock_path(out: Path, env_id: str, algo: str, seed: int) -> Path:
    return result_path(out, env_id, algo, seed).with_suffix(".lock")


def _holder_text(fd: int) -> str:
    """Who holds the lock of ``fd``, from what the holder wrote into it."""
    try:
        holder = json.loads(os.pread(fd, 4096, 0))
        return f"pid {holder['pid']} on host {holder['host']} since {holder['since']}"
    except (OSError, ValueError, KeyError, TypeError):  # locked, not written yet
        return "a process that has not written its pid yet"


def _held_error(path: Path, fd: int) -> RunHeldError:
    return RunHeldError(
        f"{path.parent.parent.name}/{path.parent.name}/{path.stem} is being trained by "
        f"{_holder_text(fd)} (lock {path}): let it finish or stop that process, then run again"
    )


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``path`` still names the file open as ``fd`` (a holder removes it when done)."""
    try:
        found, held = os.stat(path), os.fstat(fd)
    except FileNotFoundError:
        return False
    return (found.st_dev, found.st_ino) == (held.st_dev, held.st_ino)


if sys.platform == "win32":  # no flock: one writer per run is not enforced there

    @contextmanager
    def hold_run(path: Path) -> Iterator[None]:
        yield

    def holder_of(path: Path) -> str | None:
        return None

else:
    import fcntl

    @contextmanager
    def hold_run(path: Path) -> Iterator[None]:
        """Hold the run's lock file ``path`` (:func:`lock_path`) while the body runs: an
        exclusive ``flock`` that the kernel releases when this process ends, however it ends, so
        a hold left by a dead process is taken over. The file holds this process's pid, host and
        start time for :class:`RunHeldError`; it is removed when the body is done.

        :raises RunHeldError: another live process holds it.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                error = _held_error(path, fd)
                os.close(fd)
                raise error from None
            if _same_file(fd, path):
                break
            os.close(fd)  # locked a file its holder had just removed: take the new one
        try:
            since = dt.datetime.now().astimezone().isoformat(timespec="seconds")
            holder = {"pid": os.getpid(), "host": socket.gethostname(), "since": since}
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(holder).encode(), 0)
            yield
        finally:
            path.unlink(missing_ok=True)  # while still held: a waiting opener sees it go
            os.close(fd)

    def holder_of(path: Path) -> str | None:
        """The one-line refusal if a live process holds the lock file ``path``, else None.

        A lock file left by a dead holder is removed. Nothing is created.
        """
        path = Path(path)
        try:
            fd = os.open(path, os.O_RDWR)
        except FileNotFoundError:
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return str(_held_error(path, fd))
        else:
            if _same_file(fd, path):
                path.unlink()  # stale: its holder died
            return None
        finally:
            os.close(fd)


def atomic_write(path: Path, write: Callable[[IO[bytes]], object]) -> None:
    """Write ``path`` with ``write(file)`` so that readers see the old file or the whole new one:
    into a temporary file next to it, flushed to disk, then ``os.replace``. Creates the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_json(path: Path, data: Any, indent: int = 1) -> None:
    """:func:`atomic_write` of ``data`` as JSON."""
    atomic_write(path, lambda f: f.write(json.dumps(data, indent=indent).encode()))


def machine() -> str:
    """This machine in one line, for result files and the docs.

    Processor with the vector instruction set torch's CPU kernels use (cloud VMs often name only
    the vendor, and an AVX2 and an AVX-512 machine of one name differ in speed), cores, OS, Python:
    ``"AMD EPYC (AVX2), 2 cores, Linux, Python 3.11.7"``.
    """
    import torch  # here, not at the top: the result files' readers do not need it

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    simd = torch.backends.cpu.get_cpu_capability()
    return (
        f"{cpu} ({simd}), {os.cpu_count()} cores, {platform.system()}, "
        f"Python {platform.python_version()}"
    )


def replace_dir(tmp: Path, final: Path) -> None:
    """Move the finished folder ``tmp`` to ``final``, replacing it; the old one stays readable
    as ``final.old`` until the new one is in place."""
    old = final.with_name(final.name + ".old")
    if old.exists():
        shutil.rmtree(old)
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    if old.exists():
        shutil.rmtree(old)


def _check(data: Any, path: Path) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise CorruptResultError(f"{path}: expected a JSON object, got {type(data).__name__}")
    missing = [k for k in _FIELDS if k not in data]
    if missing:
        raise CorruptResultError(f"{path}: missing field(s) {missing} (a partial file?)")
    for key, kind in _FIELDS.items():
        if not isinstance(data[key], kind) or isinstance(data[key], bool):
            raise CorruptResultError(f"{path}: field {key!r} = {data[key]!r} has the wrong type")
    if data["schema"] != SCHEMA:
        raise CorruptResultError(f"{path}: schema {data['schema']!r}, expected {SCHEMA!r}")
    if data["status"] != "complete":
        raise CorruptResultError(f"{path}: status {data['status']!r}, expected 'complete'")
    expected = (path.parent.parent.name, path.parent.name, path.stem)
    found = (data["env"], data["algo"], f"seed_{data['seed']}")
    if expected != found:
        raise CorruptResultError(f"{path}: holds the run {found}, its path says {expected}")
    for point in data["curve"]:
        if not isinstance(point, dict) or any(k not in point for k in _POINT_FIELDS):
            raise CorruptResultError(f"{path}: a curve point lacks one of {_POINT_FIELDS}")
    if not data["curve"]:
        raise CorruptResultError(f"{path}: the learning curve is empty")
    return data


def check_each(items: Iterable[T], check: Callable[[T], R], headline: str) -> list[R]:
    """``check(item)`` for every item, so that one pass reports every bad file.

    :raises CorruptResultError: ``headline`` and the message of every failed check.
    """
    values, errors = [], []
    for item in items:
        try:
            values.append(check(item))
        except CorruptResultError as error:
            errors.append(str(error))
    if errors:
        raise CorruptResultError(f"{headline}:\n  " + "\n  ".join(errors))
    return values


def load_result(path: Path) -> dict[str, Any]:
    """Read and check one result file.

    :raises CorruptResultError: unreadable JSON, a missing or ill-typed field, another schema.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CorruptResultError(f"{path}: cannot be read as JSON ({error})") from error
    return _check(data, path)


def load_results(out: Path) -> list[dict[str, Any]]:
    """Every result under ``out``, sorted by (env, algo, seed).

    :raises CorruptResultError: listing every bad file, so one pass shows them all.
    :raises FileNotFoundError: no result file under ``out``.
    """
    paths = sorted(Path(out).glob("*/*/seed_*.json"))
    if not paths:
        raise FileNotFoundError(f"no results under {out} (expected <env>/<algo>/seed_<n>.json)")
    results = check_each(paths, load_result, "corrupt result file(s), delete or fix them to go on")
    return sorted(results, key=lambda r: (r["env"], r["algo"], r["seed"]))
