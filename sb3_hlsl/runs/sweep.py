"""Several seeds of one HLSL configuration, trained in parallel and ranked: :func:`train_seeds`.

HLSL's outcome depends a lot on the seed (docs/benchmarks.md), so the practical recipe is to
train a few and keep the best. A sweep's folder ``OUT``::

    OUT/sweep.json           what was asked for (env, seeds, settings, selection metric)
    OUT/seed_<k>/            one run folder per seed, exactly as ``sb3-hlsl train`` makes it,
                             plus result.json (status, phases run, error)
    OUT/tb/seed_<k>          TensorBoard: one run per seed (links to seed_<k>/tb)
    OUT/leaderboard.md|json  every seed's metrics and score, best first
    OUT/best/model.zip       a copy of the winner's model (and its metrics.json, run.json, SEED)

Seeds run in ``workers`` local processes (``backend="process"``) or as Ray tasks
(``backend="ray"``), see :mod:`~sb3_hlsl.runs.local` and :mod:`~sb3_hlsl.runs.ray_backend`. A
seed that fails is marked so on the leaderboard and the others go on; ``resume=True`` re-runs the
seeds that did not finish, each from its own newest checkpoint.
"""

from __future__ import annotations

import contextlib
import copy
import json
import multiprocessing
import os
import pathlib
import shutil
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from stable_baselines3.common.callbacks import BaseCallback

from sb3_hlsl.evaluation.score import DEFAULT_SELECT, check_select
from sb3_hlsl.runs.folder import (
    CHECKPOINTS,
    MODEL_FILE,
    RUN_FILE,
    TENSORBOARD,
    RunSpec,
    atomic_write,
    holds_run,
    train_env,
)
from sb3_hlsl.runs.leaderboard import RESULT_FILE, Leaderboard, SeedRecord, seed_folder_name
from sb3_hlsl.runs.progress import PROGRESS_MODES, SweepProgress
from sb3_hlsl.runs.worker import SeedTask

if TYPE_CHECKING:
    from sb3_hlsl.hlsl.hlsl import HLSL

__all__ = ["BACKENDS", "SWEEP_FILE", "SweepError", "holds_sweep", "read_sweep_file", "train_seeds"]

SWEEP_FILE = "sweep.json"
BACKENDS = ("process", "ray")


class SweepError(ValueError):
    """A sweep that cannot start as asked; the message names the fix. ``code``: the CLI's exit code."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


def holds_sweep(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` holds a multi-seed run."""
    path = pathlib.Path(folder)
    return (path / SWEEP_FILE).is_file() or any(path.glob("seed_*/run.json"))


def read_sweep_file(folder: str | os.PathLike) -> dict[str, Any]:
    """``sweep.json`` of a sweep folder ({} if missing or unreadable)."""
    path = pathlib.Path(folder) / SWEEP_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _check_seeds(seeds: Iterable[int]) -> list[int]:
    values = list(seeds)
    if not values:
        raise SweepError("no seeds given: pass at least one, e.g. --seeds 0 1 2 3")
    for value in values:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SweepError(f"seeds must be integers, got {value!r}")
    repeated = sorted({s for s in values if values.count(s) > 1})
    if repeated:
        raise SweepError(f"seed {', '.join(map(str, repeated))} is given more than once; give each seed once")
    return values


def _spec_from(env: str | RunSpec, hlsl_kwargs: dict[str, Any], report: dict[str, Any]) -> RunSpec:
    if isinstance(env, RunSpec):
        if hlsl_kwargs:
            raise SweepError("give HLSL keyword arguments either in the RunSpec or as keywords, not both")
        return env
    if not isinstance(env, str):
        raise SweepError(
            f"train_seeds needs a registered env id (a string: each seed makes its own env in its worker), got "
            f"{type(env).__name__}; register the env with gymnasium.register and pass its id"
        )
    if "extensions" in hlsl_kwargs:  # objects travel to the workers as their configs
        from sb3_hlsl.extensions import extensions_from_config, extensions_to_config

        hlsl_kwargs["extensions"] = extensions_to_config(extensions_from_config(hlsl_kwargs["extensions"]))
    if hasattr(hlsl_kwargs.get("schedule"), "to_dict"):
        hlsl_kwargs["schedule"] = hlsl_kwargs["schedule"].to_dict()
    try:
        json.dumps(hlsl_kwargs)
    except TypeError as err:
        raise SweepError(f"HLSL keyword arguments of a sweep must be plain values (they go in run.json): {err}") \
            from None
    return RunSpec(env_id=env, hlsl_kwargs=hlsl_kwargs, **report)


def _check_spec(spec: RunSpec, seed: int) -> None:
    """Build one model here, so a bad env or setting is one error now rather than one per worker later."""
    import gymnasium as gym

    import sb3_hlsl.envs  # noqa: F401  (registers CartPole-mod)
    from sb3_hlsl.hlsl.hlsl import HLSL

    try:
        gym.spec(spec.env_id)
    except gym.error.Error:
        raise SweepError(f"unknown env id {spec.env_id!r}") from None
    try:
        HLSL(train_env(spec.env_id), **spec.with_seed(seed).hlsl_arguments())
    except (ValueError, TypeError) as err:
        raise SweepError(str(err).splitlines()[0]) from None


def _check_backend(backend: str, ray_address: str | None) -> None:
    if backend not in BACKENDS:
        raise SweepError(f"unknown backend {backend!r}: use one of {', '.join(BACKENDS)}")
    if backend != "ray":
        if ray_address is not None:
            raise SweepError("a Ray address needs the ray backend: add --backend ray")
        return
    from sb3_hlsl.runs.ray_backend import check_ray_address, ray_available

    if not ray_available():
        raise SweepError('the ray backend needs Ray, which is not installed: pip install "sb3-hlsl[ray]"')
    if ray_address is not None:
        try:
            check_ray_address(ray_address)
        except ConnectionError as err:
            raise SweepError(str(err)) from None


def _link_tensorboard(out: pathlib.Path, seed: int) -> None:
    """``OUT/tb/seed_<k>`` -> ``seed_<k>/tb``: one TensorBoard run per seed, live while it trains."""
    link = out / TENSORBOARD / seed_folder_name(seed)
    link.parent.mkdir(parents=True, exist_ok=True)
    if link.is_symlink() or link.exists():
        return
    # No symlinks here (e.g. Windows without developer mode): the logs are copied when the seed ends.
    with contextlib.suppress(OSError):
        link.symlink_to(pathlib.Path("..") / seed_folder_name(seed) / TENSORBOARD, target_is_directory=True)


def _copy_tensorboard(out: pathlib.Path, seed: int) -> None:
    link = out / TENSORBOARD / seed_folder_name(seed)
    source = out / seed_folder_name(seed) / TENSORBOARD
    if not link.is_symlink() and source.is_dir():
        shutil.copytree(source, link, dirs_exist_ok=True)


def _write_result(folder: pathlib.Path, result: dict[str, Any]) -> None:
    """result.json of a seed: this attempt's result, with every earlier attempt kept in ``attempts``."""
    path = folder / RESULT_FILE
    previous: list[dict[str, Any]] = []
    if path.is_file():
        try:
            previous = list(json.loads(path.read_text()).get("attempts", []))
        except (OSError, ValueError):
            previous = []
    attempt = {k: result.get(k) for k in ("status", "start_phase", "phases_run", "wall_seconds", "error")}
    data = {**result, "attempts": [*previous, attempt]}
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write(path, json.dumps(data, indent=2) + "\n")


def _finished(folder: pathlib.Path) -> bool:
    return SeedRecord.from_folder(folder, 0).done


def train_seeds(
    env: str | RunSpec,
    seeds: Iterable[int],
    out: str | os.PathLike,
    backend: str = "process",
    workers: int | None = None,
    *,
    ray_address: str | None = None,
    select: str = DEFAULT_SELECT,
    resume: bool = False,
    force: bool = False,
    progress: bool | str = True,
    max_retries: int = 2,
    callback: BaseCallback | None = None,
    load_best: bool = True,
    images: bool = True,
    **hlsl_kwargs: Any,
) -> tuple[Leaderboard, HLSL | None]:
    """Train one HLSL run per seed in parallel, rank them, and copy the best to ``OUT/best/model.zip``.

    ::

        board, best = train_seeds("CartPole-mod", [0, 1, 2, 3], "runs/sweep", workers=2)
        print(board.markdown_table())   # best first
        best.predict(obs, skill=z, level=3)

    :param env: a registered env id (each worker makes its own env), or a full
        :class:`~sb3_hlsl.runs.folder.RunSpec` (its seed is ignored).
    :param seeds: the seeds, each once.
    :param out: the sweep's folder (see the module docstring for its layout).
    :param backend: ``"process"`` (local worker processes, no extra dependency) or ``"ray"``
        (``pip install "sb3-hlsl[ray]"``; Ray tasks on this machine or a cluster).
    :param workers: seeds trained at once; default: the CPU cores (process), or as many as the Ray
        cluster schedules (ray). One torch thread per seed.
    :param ray_address: a running Ray cluster to join (``host:port`` or ``auto``); None starts Ray here.
    :param select: what to rank by, higher is better: ``"score"`` (the selection score of
        :mod:`sb3_hlsl.evaluation.score`) or ``"level_<L>.<key>"`` (a key of metrics.json).
    :param resume: re-run the seeds of ``out`` that did not finish, each from its newest checkpoint
        (seeds new to ``out`` start from scratch); finished seeds are kept as they are.
    :param force: start over in an ``out`` that holds a run (the seeds asked for are retrained).
    :param progress: True: bars on a terminal (with tqdm), lines otherwise; or ``"bars"``,
        ``"lines"``, ``"none"``/False.
    :param max_retries: Ray backend: retries of a seed whose worker or node died (each from the
        seed's latest checkpoint).
    :param callback: an SB3 callback given (as a copy) to every seed's ``learn``; it must pickle.
    :param load_best: return the best model loaded (else None: the leaderboard only).
    :param images: draw each seed's atlas and latent maps in its report.
    :param hlsl_kwargs: HLSL's keyword arguments for every seed (``n_levels``, ``schedule``, any field
        of ``HierarchyConfig`` / ``TrainSettings``, ``extensions``), plain values or extension and
        ``ScheduleConfig`` objects (saved as their configs); and the report's ``report_grid`` / ``atlas_grid``.
    :return: the leaderboard (a list of :class:`~sb3_hlsl.runs.leaderboard.SeedRecord`, best
        first) and the best model (None if no seed finished or ``load_best`` is False).
    """
    if getattr(multiprocessing.current_process(), "_inheriting", False):
        # A spawned worker is importing the caller's script, which calls train_seeds again at import
        # time: stop before the folder is touched (with force=True it would be wiped).
        raise SweepError("train_seeds was called while a worker process imported your script: put the call "
                         "under `if __name__ == \"__main__\":` (the process backend starts its workers with spawn)")
    seed_list = _check_seeds(seeds)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise SweepError(f"workers must be a positive integer, got {workers!r}")
    if resume and force:
        raise SweepError("resume and force exclude each other: --resume continues the seeds, --force starts over")
    if isinstance(progress, bool):
        progress = ("bars" if _is_terminal() else "lines") if progress else "none"
    if progress not in PROGRESS_MODES:
        raise SweepError(f"progress must be True, False or one of {', '.join(PROGRESS_MODES)}, got {progress!r}")
    report_options: dict[str, Any] = {k: hlsl_kwargs.pop(k) for k in ("report_grid", "atlas_grid") if k in hlsl_kwargs}
    spec = _spec_from(env, hlsl_kwargs, {"images": images, **report_options})
    _check_backend(backend, ray_address)
    folder = pathlib.Path(out)
    known = read_sweep_file(folder)
    if holds_run(folder) or (folder / RUN_FILE).is_file():
        if not force:
            raise SweepError(f"{str(folder)!r} holds a single-seed run (model.zip or checkpoints/): pick another "
                             "--out, or start over there with --force (its model and checkpoints go)")
    elif holds_sweep(folder) and not (resume or force):
        raise SweepError(f"{str(folder)!r} already holds a multi-seed run: continue it with --resume, or start "
                         "over with --force")
    if resume and not holds_sweep(folder):
        raise SweepError(f"nothing to resume in {str(folder)!r}: it holds no multi-seed run (no {SWEEP_FILE})")
    if resume and known.get("spec"):  # the run's own settings, so new seeds match the old ones
        spec = RunSpec.from_dict(known["spec"], images=spec.images, report_grid=spec.report_grid,
                                 atlas_grid=spec.atlas_grid)
    n_levels = spec.n_levels
    try:
        select = check_select(select, n_levels)
    except ValueError as err:
        raise SweepError(str(err)) from None
    _check_spec(spec, seed_list[0])

    if force:
        for name in (MODEL_FILE, RUN_FILE, "leaderboard.md", "leaderboard.json", "metrics.json", "report.md"):
            (folder / name).unlink(missing_ok=True)
        for name in (CHECKPOINTS, "best", TENSORBOARD, *(seed_folder_name(s) for s in seed_list)):
            shutil.rmtree(folder / name, ignore_errors=True)
    all_seeds = [*[s for s in known.get("seeds", []) if s not in seed_list and not force], *seed_list]
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write(folder / SWEEP_FILE, json.dumps({
        "env": spec.env_id, "seeds": all_seeds, "select": select, "backend": backend,
        "spec": spec.to_dict(),
    }, indent=2) + "\n")

    tasks = []
    for seed in seed_list:
        seed_folder = folder / seed_folder_name(seed)
        _link_tensorboard(folder, seed)
        if resume and _finished(seed_folder):
            continue
        tasks.append(SeedTask(spec.with_seed(seed), seed_folder, resume=resume,
                              callback=None if callback is None else copy.deepcopy(callback)))

    display = SweepProgress([t.seed for t in tasks], progress, finished=len(seed_list) - len(tasks),
                            total=len(seed_list))

    def on_result(seed: int, result: dict[str, Any]) -> None:
        _write_result(folder / seed_folder_name(seed), result)
        _copy_tensorboard(folder, seed)
        display.on_result(seed, result)

    try:
        if tasks and backend == "process":
            from sb3_hlsl.runs.local import run_local

            run_local(tasks, workers or os.cpu_count() or 1, display.on_message, on_result)
        elif tasks:
            from sb3_hlsl.runs.ray_backend import run_ray

            run_ray(tasks, workers, display.on_message, on_result, address=ray_address, max_retries=max_retries)
    finally:
        display.close()
        board = Leaderboard([SeedRecord.from_folder(folder / seed_folder_name(s), s, select) for s in all_seeds],
                            select)
        board.write(folder)
    best_model = None
    if load_best and board.best is not None:
        from sb3_hlsl.hlsl.hlsl import HLSL

        best_model = HLSL.load(folder / "best" / MODEL_FILE)
    return board, best_model


def _is_terminal() -> bool:
    import importlib.util
    import sys

    return sys.stderr.isatty() and importlib.util.find_spec("tqdm") is not None
