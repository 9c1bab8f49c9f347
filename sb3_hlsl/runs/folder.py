"""One training run in one folder: what ``sb3-hlsl train`` makes, and what every seed of a sweep makes.

A run folder holds everything about one run, so it is resumable and inspectable from the folder alone:

- ``run.json``: the env, the seed and the settings the run was started with;
- ``tb/``: the TensorBoard logs;
- ``checkpoints/``: ``phase_XX_levelL.zip`` after every phase, ``latest.zip`` (the newest of those)
  and ``interrupted.zip`` after a Ctrl-C;
- ``model.zip``: the trained model, once the schedule has run to its end;
- the report: ``metrics.json``, ``report.md`` and the atlas and latent-map pictures.

:func:`open_run` starts a new run or resumes one, :func:`finish_run` saves the model and writes
the report. The single-seed CLI and the multi-seed workers both go through them, so a seed's
folder in a sweep is exactly a single-seed run folder.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import tempfile
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from sb3_hlsl.evaluation.atlas import DEFAULT_ATLAS_POINTS
from sb3_hlsl.training.diagnostics import DEFAULT_GRID_POINTS

if TYPE_CHECKING:
    from sb3_hlsl.evaluation.report import Report
    from sb3_hlsl.hlsl.hlsl import HLSL

__all__ = [
    "CHECKPOINTS",
    "DEFAULT_ENV",
    "MODEL_FILE",
    "RUN_FILE",
    "TENSORBOARD",
    "RunFolderError",
    "RunOutcome",
    "RunSpec",
    "atomic_write",
    "finish_run",
    "holds_run",
    "migrate_hlsl_kwargs",
    "newest_checkpoint",
    "open_run",
    "read_run_file",
    "train_env",
]

DEFAULT_ENV = "CartPole-mod"
RUN_FILE = "run.json"
MODEL_FILE = "model.zip"
CHECKPOINTS = "checkpoints"
TENSORBOARD = "tb"


class RunFolderError(ValueError):
    """A problem with a run folder or its settings that the user can fix; the message names the fix."""


@dataclass(frozen=True)
class RunSpec:
    """What a run trains: the env, the seed and HLSL's settings, plus how its report is written.

    :param env_id: a registered Gymnasium env id (a string, so the spec can travel to a worker process).
    :param seed: HLSL's seed.
    :param hlsl_kwargs: every other ``HLSL`` keyword argument (``n_levels``, ``schedule``, any field of
        ``HierarchyConfig`` / ``TrainSettings``, ``extensions`` as config dicts), JSON values only:
        they go in run.json as they are.
    :param report: write the report at the end (its numbers are what a sweep ranks seeds by).
    :param images: draw the atlas and latent maps in the report (needs Matplotlib).
    :param report_grid: metrics grid points per latent dimension of the report.
    :param atlas_grid: atlas grid points per latent dimension.
    """

    env_id: str = DEFAULT_ENV
    seed: int = 0
    hlsl_kwargs: dict[str, Any] = field(default_factory=dict)
    report: bool = True
    images: bool = True
    report_grid: int = DEFAULT_GRID_POINTS
    atlas_grid: int = DEFAULT_ATLAS_POINTS

    def __post_init__(self) -> None:
        object.__setattr__(self, "hlsl_kwargs", migrate_hlsl_kwargs(self.hlsl_kwargs))

    @classmethod
    def from_dict(cls, data: dict[str, Any], **changes: Any) -> RunSpec:
        """A spec from its saved form (``sweep.json``), also the older one with ``n_levels`` / ``schedule`` /
        ``grid_points`` beside ``hlsl_kwargs``."""
        data = dict(data)
        kwargs = dict(data.pop("hlsl_kwargs", None) or {})
        for old, new in (("n_levels", "n_levels"), ("schedule", "schedule"), ("grid_points", "grid_points_per_dim")):
            if old in data:
                value = data.pop(old)
                if value is not None and not (old == "schedule" and value == "default"):
                    kwargs.setdefault(new, value)
        return cls(**{**data, "hlsl_kwargs": kwargs, **changes})

    @property
    def n_levels(self) -> int:
        from sb3_hlsl.model.config import HierarchyConfig

        return int(self.hlsl_kwargs.get("n_levels", HierarchyConfig().n_levels))

    @property
    def schedule_name(self) -> str:
        """The schedule's name ("default", "quick"), or "custom" for a list of phases."""
        schedule = self.hlsl_kwargs.get("schedule", "default")
        if isinstance(schedule, str):
            return schedule
        return str(schedule.get("name", "default")) if isinstance(schedule, dict) else "custom"

    def to_dict(self) -> dict[str, Any]:
        """What ``sweep.json`` keeps of the spec (its report options are given again on resume)."""
        return {"env_id": self.env_id, "hlsl_kwargs": dict(self.hlsl_kwargs)}

    def run_json(self) -> dict[str, Any]:
        """The content of ``run.json`` (``env`` and ``seed`` are what ``train --resume`` reads back)."""
        return {"env": self.env_id, "seed": self.seed, "hlsl_kwargs": dict(self.hlsl_kwargs)}

    def hlsl_arguments(self) -> dict[str, Any]:
        """The keyword arguments of ``HLSL(env, ...)`` this spec stands for (no folders, no env)."""
        return {**self.hlsl_kwargs, "seed": self.seed}

    def with_seed(self, seed: int) -> RunSpec:
        return replace(self, seed=int(seed))


def migrate_hlsl_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """``hlsl_kwargs`` of an older run.json / sweep.json in today's form (old option fields -> extensions).

    Only the keys that moved change; anything else, right or wrong, is left for ``HLSL`` to accept or
    to reject with its own error.
    """
    from sb3_hlsl.extensions.legacy import split_legacy_settings

    out, moved = split_legacy_settings(kwargs)
    if moved:
        out["extensions"] = [*out.get("extensions", []), *moved]
    cycles = {k: out.pop(k) for k in ("n_cycles", "n_level2_cycles") if k in out}
    cycles = {k: v for k, v in cycles.items() if v is not None}
    if cycles:
        schedule = out.get("schedule", "default")
        base = {"name": schedule} if isinstance(schedule, str) else dict(schedule)
        out["schedule"] = {**base, **cycles}
    return out


@dataclass
class RunOutcome:
    """A finished run.

    :param model_path: ``model.zip`` in the run folder.
    :param metrics: the content of ``metrics.json`` (None without a report).
    :param report: the report written (None without one).
    """

    model_path: pathlib.Path
    metrics: dict[str, Any] | None
    report: Report | None


def atomic_write(path: str | os.PathLike, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename: a reader sees the old file or the new one."""
    target = pathlib.Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}-", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data.encode() if isinstance(data, str) else data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def read_run_file(folder: str | os.PathLike) -> dict[str, Any]:
    """``run.json`` of a run folder as a dict ({} if missing or unreadable)."""
    path = pathlib.Path(folder) / RUN_FILE
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def newest_checkpoint(folder: str | os.PathLike) -> pathlib.Path | None:
    """The checkpoint a resume starts from: ``latest.zip`` or ``interrupted.zip``, whichever is newer."""
    checkpoints = pathlib.Path(folder) / CHECKPOINTS
    candidates = [p for p in (checkpoints / "latest.zip", checkpoints / "interrupted.zip") if p.is_file()]
    return max(candidates, key=lambda p: p.stat().st_mtime_ns) if candidates else None


def holds_run(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` holds a single run (a model or checkpoints)."""
    path = pathlib.Path(folder)
    return (path / MODEL_FILE).exists() or (path / CHECKPOINTS).exists()


def train_env(env_id: str) -> Any:
    """The env HLSL trains on, as a one-env DummyVecEnv.

    Passed as a VecEnv so SB3 does not wrap it in a ``Monitor`` (episode rewards mean nothing to
    HLSL), which would also keep HLSL's batched samplers from re-making non-CartPole envs from its spec.
    """
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    return DummyVecEnv([lambda: gym.make(env_id)])


def _load(path: pathlib.Path, **kwargs: Any) -> HLSL:
    from sb3_hlsl.hlsl.hlsl import HLSL, check_hlsl_zip

    try:
        check_hlsl_zip(path)
        return HLSL.load(path, **kwargs)
    except (ValueError, KeyError, RuntimeError, zipfile.BadZipFile, EOFError, FileNotFoundError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise RunFolderError(f"cannot load {str(path)!r}: {first}") from None


def open_run(
    out: str | os.PathLike,
    spec: RunSpec,
    resume: bool = False,
    force: bool = False,
    log: Callable[[str], None] = print,
) -> HLSL:
    """The model of the run in ``out``: a new one (``run.json`` written), or the resumed one.

    :param resume: continue from the newest checkpoint (an error if there is none).
    :param force: start over in a folder that already holds a run (its model and checkpoints go,
        but only once the new model is known to build).
    :param log: where the one-line messages go (what is trained where, what is resumed from where).
    """
    from sb3_hlsl.hlsl.hlsl import HLSL

    folder = pathlib.Path(out)
    checkpoints, tb = folder / CHECKPOINTS, folder / TENSORBOARD
    if resume:
        start = newest_checkpoint(folder)
        if start is None:
            raise RunFolderError(
                f"nothing to resume in {str(folder)!r}: no checkpoints/latest.zip or checkpoints/interrupted.zip"
            )
        model = _load(start, env=train_env(spec.env_id), checkpoint_dir=str(checkpoints), tensorboard_log=str(tb))
        t = model.trainer
        if t.done:
            log(f"the run in {folder} has already finished its schedule ({start.relative_to(folder)}); "
                "writing model.zip and the report")
        else:
            log(f"resuming {folder} from {start.relative_to(folder)}: phase {t.phase_index + 1}/{len(t.schedule)}, "
                f"{model.num_timesteps} env steps so far")
        return model
    if holds_run(folder) and not force:
        raise RunFolderError(
            f"{str(folder)!r} already holds a run (model.zip or checkpoints/); continue it with --resume or start "
            "over with --force"
        )
    try:
        model = HLSL(train_env(spec.env_id), verbose=0, checkpoint_dir=str(checkpoints), tensorboard_log=str(tb),
                     **spec.hlsl_arguments())
    except (ValueError, TypeError) as err:
        raise RunFolderError(str(err).splitlines()[0]) from None
    if force:  # only once the new run is known to start: a stale checkpoint must not be resumed later
        shutil.rmtree(checkpoints, ignore_errors=True)
        (folder / MODEL_FILE).unlink(missing_ok=True)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RUN_FILE).write_text(json.dumps(spec.run_json(), indent=2) + "\n")
    extensions = ", ".join(c["name"] for c in model.extensions_config) or "none, the paper's algorithm"
    log(f"training HLSL on {spec.env_id} (seed {spec.seed}, {spec.n_levels} levels, {spec.schedule_name} schedule: "
        f"{len(model.schedule)} phases; extensions: {extensions}) in {folder}")
    return model


def finish_run(model: HLSL, out: str | os.PathLike, spec: RunSpec) -> RunOutcome:
    """Save ``model.zip`` and, with ``spec.report``, write the report (metrics.json, report.md, pictures)."""
    folder = pathlib.Path(out)
    model_path = folder / MODEL_FILE
    model.save(model_path)
    if not spec.report:
        return RunOutcome(model_path, None, None)
    from sb3_hlsl.evaluation.report import write_report

    report = write_report(model.hierarchy, folder, spec.env_id, model_path=model_path,
                          grid_points=spec.report_grid, atlas_points=spec.atlas_grid, images=spec.images,
                          extensions=model.extensions_config)
    return RunOutcome(model_path, report.metrics, report)
