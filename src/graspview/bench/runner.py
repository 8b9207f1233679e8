"""Run a protocol's episodes: local process pool or Ray, resumable, one JSON row per episode.

``episodes.jsonl`` is the run's only state. The parent process is its single writer: each finished
episode is appended as one line (flushed and fsynced) with its key; a re-run reads the file, skips
the keys already there and runs the rest, so an interrupted run continues where it stopped and no
episode is counted twice. A torn last line (the process was killed mid-write) is dropped on resume.

Episodes are independent and fully determined by their options (seed included), so the local pool
and Ray give identical rows apart from wall-clock timings and the worker's host/pid.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from graspview.bench.episode_task import EpisodeTask
from graspview.demo import DemoConfig
from graspview.errors import GraspViewError, OutputError

# An episode function maps options to the row's ``result`` (EpisodeResult.to_dict() content).
# Tests inject fast fakes; for process pools and Ray it must be a picklable module-level function.
EpisodeFn = Callable[[DemoConfig], dict[str, Any]]

EPISODES_FILE = "episodes.jsonl"
LOCK_FILE = ".graspview.lock"
ENGINES: tuple[str, ...] = ("local", "ray")
SCENE_FAILED = "scene_failed"  # the harness could not build the scene: excluded from rates


class ResumeMismatchError(GraspViewError, ValueError):
    """``episodes.jsonl`` holds a row whose key matches but whose episode options differ."""


class OutputLockedError(OutputError):
    """Another run holds the benchmark output folder; the message names its pid and host."""


# Folders this process holds, with a nesting count (bench_command locks --out, run_tasks the
# protocol's folder, which may be the same one).
_HELD: dict[Path, tuple[int, int]] = {}


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


@contextmanager
def locked_output(out: Path) -> Iterator[Path]:
    """Hold ``out/.graspview.lock`` while a run writes into ``out``: a second run on the same
    folder is refused with :class:`OutputLockedError` naming the holder's pid and host.

    The lock is an ``flock`` on that file (POSIX): the kernel drops it when its process ends,
    however it ends, so a lock file left by a killed run (a dead pid in it) never blocks a new
    run. The file stays (removing it would race with a run opening it). Without ``fcntl``
    (Windows) the pid written in the file decides: a live pid refuses, a dead one is taken over.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    key = out.resolve()
    if key in _HELD:  # re-entrant within this process
        fd, count = _HELD[key]
        _HELD[key] = (fd, count + 1)
        try:
            yield out
        finally:
            fd, count = _HELD[key]
            _HELD[key] = (fd, count - 1)
        return
    path = out / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        _acquire(fd, path, out)
    except BaseException:
        os.close(fd)
        raise
    os.ftruncate(fd, 0)
    holder = {
        "pid": os.getpid(),
        "host": platform.node(),
        "since": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    os.write(fd, (json.dumps(holder) + "\n").encode())
    os.fsync(fd)
    _HELD[key] = (fd, 1)
    try:
        yield out
    finally:
        del _HELD[key]
        try:
            os.ftruncate(fd, 0)
        finally:
            os.close(fd)  # releases the flock


def _holder(path: Path) -> dict[str, Any]:
    try:
        value = json.loads(path.read_text() or "{}")
    except (OSError, json.JSONDecodeError):
        return {}
    return value if isinstance(value, dict) else {}


def _acquire(fd: int, path: Path, out: Path) -> None:
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        holder = _holder(path)
        pid = holder.get("pid")
        if isinstance(pid, int) and pid != os.getpid() and _pid_alive(pid):
            raise OutputLockedError(_locked_message(out, holder)) from None
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise OutputLockedError(_locked_message(out, _holder(path))) from None


def _locked_message(out: Path, holder: dict[str, Any]) -> str:
    who = f"pid {holder.get('pid', '?')} on {holder.get('host', '?')}"
    since = f" since {holder['since']}" if holder.get("since") else ""
    return (
        f"{out} is in use by another benchmark run ({who}{since}): two runs on one folder would "
        "interleave their episodes; wait for it to finish or choose another --out"
    )


@dataclass(frozen=True)
class RunStats:
    total: int  # episodes in the protocol
    skipped: int  # already in episodes.jsonl
    ran: int  # run now
    wall_s: float


def run_real_episode(
    options: DemoConfig, scorer_options: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The default episode function: the real scene generator and pipeline (graspview.demo).

    ``scorer_options``: keyword arguments of the scorer backend (the ``vlm`` scorer's server).
    """
    from graspview.demo import run_episode, with_flags

    if scorer_options:
        options = with_flags(options, scorer_options=scorer_options)
    result, _artifacts = run_episode(options)
    return result.to_dict()


def _init_worker(log_folder: str | None = None) -> None:
    # Each worker renders headless; set before mujoco is first imported in that process.
    os.environ.setdefault("MUJOCO_GL", "egl")
    if log_folder is not None:
        _log_to_file(Path(log_folder))


def _log_to_file(folder: Path) -> None:
    """A spawned worker's log (tracebacks of episodes that ended in ``error`` included) goes to
    ``folder/worker-<pid>.log``, created on the first record; without a handler Python would print
    ERROR records with their tracebacks on the terminal."""
    import logging

    root = logging.getLogger()
    if any(getattr(h, "_graspview_worker", False) for h in root.handlers):
        return
    handler = logging.FileHandler(folder / f"worker-{os.getpid()}.log", delay=True)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    handler._graspview_worker = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    logging.captureWarnings(True)


def execute_task(task: EpisodeTask, episode_fn: EpisodeFn | None = None) -> dict[str, Any]:
    """Run one task and return its ``episodes.jsonl`` row (never raises for a failed scene)."""
    _init_worker()
    fn = episode_fn or run_real_episode
    t0 = time.perf_counter()
    try:
        result = fn(task.options)
        error = None
    except Exception as exc:  # the row records it; other episodes go on
        from graspview.sim.scene import SceneGenerationError

        kind = SCENE_FAILED if isinstance(exc, SceneGenerationError) else "error"
        result = {"status": kind, "success": False, "reason": f"{type(exc).__name__}: {exc}"}
        error = kind
    return {
        "key": task.key,
        "protocol": task.protocol,
        "cell": task.cell_id,
        "factors": task.factors,
        "trial": task.trial,
        "seed": task.seed,
        **task.extra,
        "options": asdict(task.options),
        "harness_error": error,
        "wall_s": round(time.perf_counter() - t0, 3),
        "host": f"{platform.node()}:{os.getpid()}",
        "rss_mb": _rss_mb(),  # the worker's resident memory after the episode (leak watch)
        "result": result,
    }


def _rss_mb() -> float | None:
    """This process's resident set size in MB (Linux ``/proc``; None elsewhere)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return round(pages * os.sysconf("SC_PAGE_SIZE") / 1e6, 1)


def read_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of an ``episodes.jsonl``, first occurrence of each key only (a torn line is skipped)."""
    rows: list[dict[str, Any]] = []
    seen: set[str] = set()
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a torn write from a killed run; that episode runs again
        if row.get("key") in seen:
            continue
        seen.add(row["key"])
        rows.append(row)
    return rows


def _repair(path: Path) -> None:
    """Drop a torn (unterminated or unparsable) tail so appends start on a fresh line."""
    if not path.exists():
        return
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    good = []
    for line in lines:
        try:
            json.loads(line)
        except json.JSONDecodeError:
            continue
        good.append(line if line.endswith("\n") else line + "\n")
    repaired = "".join(good)
    if repaired != text:
        path.write_text(repaired)


def pending_tasks(tasks: list[EpisodeTask], path: Path) -> tuple[list[EpisodeTask], int]:
    """Tasks without a row in ``path``; checks that finished rows ran the same options."""
    done = {row["key"]: row for row in read_rows(path)}
    todo: list[EpisodeTask] = []
    for task in tasks:
        row = done.get(task.key)
        if row is None:
            todo.append(task)
        elif row.get("options") != json.loads(json.dumps(asdict(task.options))):
            raise ResumeMismatchError(
                f"{path} already holds {task.key} run with different options "
                f"({row.get('options')} vs {asdict(task.options)}): the protocol or --seed "
                "changed since; use a fresh --out directory"
            )
    return todo, len(tasks) - len(todo)


def _run_local(
    todo: list[EpisodeTask], workers: int, episode_fn: EpisodeFn | None, out: Path | None = None
) -> Iterator[dict[str, Any]]:
    if workers <= 1:
        for task in todo:
            yield execute_task(task, episode_fn)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    logs = None
    if out is not None and todo:
        (out / "logs").mkdir(exist_ok=True)
        logs = str(out / "logs")
    # spawn: forked children would inherit the parent's GL/numba/torch state (not fork-safe).
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        workers, mp_context=context, initializer=_init_worker, initargs=(logs,)
    ) as pool:
        # A set we drop each finished future from: a list would keep every row in memory until
        # the run ends (measured: +300 MB for 150 rows of 2 MB; the 240-episode soak's parent grew
        # 190 -> 229 MB).
        pending = {pool.submit(execute_task, task, episode_fn) for task in todo}
        try:
            for future in as_completed(pending):
                pending.discard(future)
                yield future.result()
        finally:
            for future in pending:
                future.cancel()  # on interruption, queued episodes are dropped, not run


def _run_ray(
    todo: list[EpisodeTask], workers: int, episode_fn: EpisodeFn | None, address: str | None
) -> Iterator[dict[str, Any]]:
    from graspview.errors import require

    ray = require("ray", feature="the ray engine", extra="ray")
    if not ray.is_initialized():
        # address=None starts a local instance; "auto" or "ray://host:10001" joins a cluster.
        ray.init(address=address, runtime_env={"env_vars": {"MUJOCO_GL": "egl"}})
    remote_task = ray.remote(num_cpus=1)(execute_task)
    # Keep at most ``workers`` episodes in flight when asked (0: let Ray schedule all of them).
    limit = workers if workers > 0 else len(todo)
    queue = list(todo)
    in_flight = [
        remote_task.remote(queue.pop(0), episode_fn) for _ in range(min(limit, len(queue)))
    ]
    try:
        while in_flight:
            done, in_flight = ray.wait(in_flight, num_returns=1)
            yield ray.get(done[0])
            if queue:
                in_flight.append(remote_task.remote(queue.pop(0), episode_fn))
    finally:
        for ref in in_flight:  # interrupted: the cluster stops the episodes nobody will record
            ray.cancel(ref)


def run_tasks(
    tasks: list[EpisodeTask],
    out: Path,
    *,
    workers: int = 1,
    engine: str = "local",
    episode_fn: EpisodeFn | None = None,
    progress: bool = True,
    ray_address: str | None = None,
    description: str = "episodes",
) -> RunStats:
    """Run the tasks not yet in ``out/episodes.jsonl`` and append a row for each as it finishes."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    if workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    out = Path(out)
    with locked_output(out):  # one writer per folder: a second run is refused, not interleaved
        path = out / EPISODES_FILE
        _repair(path)
        todo, skipped = pending_tasks(tasks, path)
        t0 = time.perf_counter()
        rows: Iterable[dict[str, Any]]
        if engine == "ray":
            rows = _run_ray(todo, workers, episode_fn, ray_address)
        else:
            rows = _run_local(todo, workers, episode_fn, out)
        ran = 0
        with (
            path.open("a") as sink,
            _progress(progress, description, len(tasks), skipped) as advance,
        ):
            for row in rows:
                sink.write(json.dumps(row) + "\n")
                sink.flush()
                os.fsync(sink.fileno())
                ran += 1
                advance(row)
    return RunStats(len(tasks), skipped, ran, time.perf_counter() - t0)


class _progress:
    """A rich progress bar with ETA (or nothing), as a context manager yielding ``advance(row)``."""

    def __init__(self, enabled: bool, description: str, total: int, done: int) -> None:
        self.enabled, self.description, self.total, self.done = enabled, description, total, done
        self.successes = 0

    def __enter__(self) -> Callable[[dict[str, Any]], None]:
        if not self.enabled:
            return lambda row: None
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[note]}"),
            console=Console(stderr=True),
            transient=False,
        )
        self.bar.start()
        # The ETA counts only episodes run now: the resumed ones took no time in this run.
        self.task = self.bar.add_task(
            self.description, total=self.total - self.done, note=f"(resumed {self.done})"
        )

        def advance(row: dict[str, Any]) -> None:
            self.successes += bool(row["result"].get("success"))
            self.bar.update(
                self.task,
                advance=1,
                note=f"(resumed {self.done}) {self.successes} successes",
            )

        return advance

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self.bar.stop()
