"""``graspview bench PROTOCOL`` and ``graspview bench clear``: run a protocol's episodes, then
write its tables and plots.

``all`` runs every protocol, each in its own subdirectory of ``--out`` (``out/objects``, ...).
These are the commands' bodies: they check the options, hold the output folder, drive the
benchmark library (:mod:`graspview.bench`) and print what a user reads; the library never
imports them.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console

from graspview.bench import clear as BC
from graspview.bench import protocols as P
from graspview.bench.episode_task import EpisodeTask
from graspview.bench.report import report_protocol
from graspview.bench.runner import EpisodeFn, read_rows, run_real_episode, run_tasks
from graspview.clear import GRASPABLE

MAX_TRIALS = 10_000  # per cell; more is a typo (and days of work), not a benchmark


def check_bench_arguments(arguments: dict[str, Any]) -> None:
    """Refuse bench arguments that cannot run, before anything is created (UsageError naming the
    option; MissingExtraError for the ray engine without the extra)."""
    from graspview.bench.runner import ENGINES
    from graspview.errors import UsageError, require
    from graspview.outputs import check_output_dir

    try:
        P.expand(arguments["protocol"])
    except ValueError as exc:
        raise UsageError(str(exc)) from exc

    def whole(name: str, value: Any, lo: int, hi: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise UsageError(f"--{name} must be a whole number in [{lo}, {hi}], got {value!r}")

    whole("trials", arguments["trials"], 1, MAX_TRIALS)
    whole("workers", arguments["workers"], 0, 256)
    whole("seed", arguments["seed"], 0, 2**63 - 1)
    if arguments["engine"] not in ENGINES:
        raise UsageError(
            f"--engine must be one of {', '.join(ENGINES)}, got {arguments['engine']!r}"
        )
    if bool(arguments.get("vlm_base_url")) != bool(arguments.get("vlm_model")):
        raise UsageError("the vlm scorer needs both --vlm-base-url and --vlm-model")
    check_output_dir(arguments["out"])
    if arguments["engine"] == "ray":
        require("ray", feature="the ray engine", extra="ray")


def _checked_and_locked(fn: Callable[..., int]) -> Callable[..., int]:
    """Check the arguments, then hold ``out``'s lock for the whole run: episodes, tables and plots
    of one folder come from one run (a second run on it is refused, naming the holder's pid)."""
    import inspect

    signature = inspect.signature(fn)

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> int:
        from graspview.bench.runner import locked_output

        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        check_bench_arguments(dict(bound.arguments))
        with locked_output(Path(bound.arguments["out"])):
            return fn(*bound.args, **bound.kwargs)

    return wrapper


@dataclass(frozen=True)
class _RunSettings:
    """How the runner runs a protocol's tasks (the same for every protocol of one command)."""

    workers: int
    engine: str
    progress: bool
    ray_address: str | None


def _scorers_and_episode_fn(
    vlm_base_url: str | None, vlm_model: str | None, episode_fn: EpisodeFn | None
) -> tuple[tuple[str, ...], EpisodeFn | None]:
    """The scorers protocol's scorers and the episode function: the ``vlm`` scorer joins both
    when its server is given."""
    scorers = P.SCORERS
    fn = episode_fn
    if vlm_base_url or vlm_model:
        if not (vlm_base_url and vlm_model):
            raise ValueError("the vlm scorer needs both vlm_base_url and vlm_model")
        if fn is None:
            options: dict[str, Any] = {
                "vlm_backend": "openai",
                "base_url": vlm_base_url,
                "model": vlm_model,
            }
            fn = functools.partial(run_real_episode, scorer_options=options)
        scorers = (*scorers, "vlm")
    return scorers, fn


def _protocol_tasks(
    name: str,
    trials: int,
    seed: int,
    scorers: tuple[str, ...],
    geometries: tuple[str, ...],
    overrides: dict[str, Any] | None,
    only: tuple[str, ...],
) -> list[EpisodeTask]:
    """The tasks of protocol ``name``, only the cells ``only`` names when it names any."""
    tasks = P.tasks(
        name, trials, base_seed=seed, scorers=scorers, geometries=geometries,
        overrides=overrides,
    )  # fmt: skip
    if only:
        tasks = [t for t in tasks if any(s in t.cell_id for s in only)]
        if not tasks:
            raise ValueError(f"no cell of {name!r} matches --only {list(only)}")
    return tasks


def _run_and_report(
    name: str,
    directory: Path,
    tasks: list[EpisodeTask],
    run_fn: EpisodeFn | None,
    settings: _RunSettings,
    console: Console,
) -> None:
    """Run one protocol's tasks into ``directory``, write its report and say what was written."""
    t0 = time.perf_counter()
    stats = run_tasks(
        tasks,
        directory,
        workers=settings.workers,
        engine=settings.engine,
        episode_fn=run_fn,
        progress=settings.progress,
        ray_address=settings.ray_address,
        description=name,
    )
    written = report_protocol(name, directory)
    console.print(
        f"{name}: {stats.ran} episodes run, {stats.skipped} resumed, of {stats.total}, "
        f"in {time.perf_counter() - t0:.0f} s\n" + "\n".join(f"wrote {p}" for p in written)
    )


def _crashed_keys(folders: Sequence[Path]) -> list[str]:
    """Keys of the rows in ``folders`` whose episode crashed (status ``error``)."""
    return [
        row["key"]
        for folder in folders
        for row in read_rows(folder / "episodes.jsonl")
        if (row.get("result") or {}).get("status") == "error"
    ]


@_checked_and_locked
def bench_command(
    protocol: str,
    trials: int = P.DEFAULT_TRIALS,
    workers: int = 1,
    out: Path = Path("bench-out"),
    engine: str = "local",
    seed: int = 0,
    *,
    vlm_base_url: str | None = None,
    vlm_model: str | None = None,
    ray_address: str | None = None,
    progress: bool = True,
    quiet: bool = False,
    episode_fn: EpisodeFn | None = None,
    overrides: dict[str, Any] | None = None,
    geometries: tuple[str, ...] = P.GEOMETRIES,
    only: tuple[str, ...] = (),
) -> int:
    """Run ``protocol`` (or ``all``) with ``trials`` episodes per cell; returns the exit code.

    ``vlm_base_url`` + ``vlm_model``: add the ``vlm`` scorer (an OpenAI-compatible server) to the
    ``scorers`` protocol. ``ray_address``: a Ray cluster for ``engine="ray"`` (None: local Ray).
    ``overrides``: episode options set in every cell that does not fix them itself (e.g.
    ``{"planner": "contact-graspnet"}``; see :func:`graspview.bench.protocols.tasks`).
    ``geometries``: the geometry backends of the ``objects`` and ``nbv`` RGB cells. ``only``: run
    just the cells whose id contains one of these strings (e.g. ``"rung=perfect geometry"``).
    Re-running with the same ``out`` resumes.
    """
    console = Console(stderr=True, quiet=quiet)
    names = P.expand(protocol)
    scorers, fn = _scorers_and_episode_fn(vlm_base_url, vlm_model, episode_fn)
    settings = _RunSettings(workers, engine, progress and not quiet, ray_address)
    out = Path(out)
    folders = [out / name if len(names) > 1 else out for name in names]
    for name, directory in zip(names, folders, strict=True):
        tasks = _protocol_tasks(name, trials, seed, scorers, geometries, overrides, only)
        run_fn = fn
        if name == P.CLEAR and episode_fn is None:
            run_fn = BC.clear_episode_fn(directory)  # a clearing run per row, checkpointed
        _run_and_report(name, directory, tasks, run_fn, settings, console)
    if len(names) > 1:
        # one page with every table, for the README's Results section
        parts = [(out / name / "tables.md").read_text() for name in names]
        (out / "tables.md").write_text("\n\n".join(parts))
        console.print(f"wrote {out / 'tables.md'}")
    # An episode that crashed (status "error") is a bug, not a result: say so in the exit code.
    crashed = _crashed_keys(folders)
    if crashed:
        console.print(f"[red]{len(crashed)} episode(s) crashed[/red], e.g. {crashed[:3]}")
        return 1
    return 0


def bench_smoke(out: Path, *, workers: int = 1, progress: bool = False) -> int:
    """CI smoke test: ``--trials 2`` of every protocol through the real pipeline."""
    return bench_command(P.ALL, trials=2, workers=workers, out=out, progress=progress, quiet=False)


def bench_clear_command(
    *,
    layouts: Sequence[str] = BC.LAYOUTS,
    objects: int = BC.DEFAULT_OBJECTS,
    rounds: int | None = None,
    trials: int = BC.DEFAULT_TRIALS,
    workers: int = 1,
    out: Path = Path("bench-out/clear"),
    seed: int = 0,
    methods: Sequence[str] = tuple(BC.METHOD_NAMES),
    planners: Sequence[str] = BC.PLANNERS,
    query: str = "everything",
    overrides: dict[str, Any] | None = None,
    policy: str = GRASPABLE,
    engine: str = "local",
    ray_address: str | None = None,
    progress: bool = True,
    quiet: bool = False,
    episode_fn: Any = None,
) -> int:
    """Run the clear protocol's grid, then write its tables; re-running with the same ``out``
    resumes. Returns 1 when a round crashed (a bug, not a result), else 0."""
    from graspview.bench.runner import EPISODES_FILE
    from graspview.clear import ClearInputError
    from graspview.outputs import check_output_dir
    from graspview.sim.clutter import check_layout

    console = Console(stderr=True, quiet=quiet)
    check_output_dir(out)
    for layout in layouts:
        try:
            check_layout(layout)
        except ValueError as exc:
            raise ClearInputError(str(exc)) from exc
    tasks = BC.clear_tasks(
        trials, base_seed=seed, layouts=layouts, objects=objects, rounds=rounds,
        methods=methods, planners=planners, query=query, overrides=overrides, policy=policy,
    )  # fmt: skip
    out = Path(out)
    t0 = time.perf_counter()
    stats = run_tasks(
        tasks,
        out,
        workers=workers,
        engine=engine,
        episode_fn=episode_fn or BC.clear_episode_fn(out),
        progress=progress and not quiet,
        ray_address=ray_address,
        description=BC.PROTOCOL,
    )
    written = BC.report_clear(out)
    console.print(
        f"clear: {stats.ran} runs run, {stats.skipped} resumed, of {stats.total}, in "
        f"{time.perf_counter() - t0:.0f} s\n" + "\n".join(f"wrote {p}" for p in written)
    )
    crashed = [
        row["key"]
        for row in read_rows(out / EPISODES_FILE)
        if (row.get("result") or {}).get("status") == "error"
    ]
    if crashed:
        console.print(f"[red]{len(crashed)} run(s) had crashed rounds[/red], e.g. {crashed[:3]}")
        return 1
    return 0
