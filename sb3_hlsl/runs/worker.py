"""What a worker does with one seed, whichever backend runs it: train (or resume) its run folder and report.

:func:`run_seed` never raises for a failed seed: a crash, a divergence or an interrupt becomes a
result with its status and error, so one seed's failure is data for the leaderboard, not the end of
the sweep. The backends differ only in where the folder lives (the sweep's own folder for local
processes, a temporary one whose files travel back as bytes for Ray) and in how messages travel.

Messages (``report``) are small dicts with an ``event``:

- ``start``: the attempt began (``pid``, ``start_phase``, ``n_phases``, ``iterations_total``, ...);
- ``iteration``: an iteration finished (``phase``, ``level``, ``iteration``, ``env_steps``, ...);
- ``log``: one line of what :func:`~sb3_hlsl.runs.folder.open_run` says.
"""

from __future__ import annotations

import copy
import os
import pathlib
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from sb3_hlsl.runs.folder import CHECKPOINTS, RunFolderError, RunSpec, finish_run, newest_checkpoint, open_run

__all__ = ["SeedProgress", "SeedTask", "run_seed"]

Report = Callable[[dict[str, Any]], None]
#: called with the checkpoint files a finished phase (or an interrupt) wrote
OnCheckpoint = Callable[[list[pathlib.Path]], None]


@dataclass
class SeedTask:
    """One seed's job.

    :param spec: what to train (its ``seed`` is this task's seed).
    :param folder: the seed's run folder.
    :param resume: continue from the folder's newest checkpoint if it has one (else start afresh).
    :param callback: an SB3 callback for this seed's ``learn`` (a copy of the sweep's), or None.
    """

    spec: RunSpec
    folder: pathlib.Path
    resume: bool = False
    callback: BaseCallback | None = None

    @property
    def seed(self) -> int:
        return self.spec.seed


class SeedProgress(BaseCallback):
    """Reports every finished iteration, and hands each phase's new checkpoint files to ``on_checkpoint``."""

    def __init__(self, report: Report, on_checkpoint: OnCheckpoint | None = None) -> None:
        super().__init__()
        self.report = report
        self.on_checkpoint = on_checkpoint

    def _on_step(self) -> bool:
        record = self.locals.get("record")
        if record is None:
            return True
        trainer = self.model.trainer  # type: ignore[union-attr,attr-defined]
        self.report({
            "event": "iteration", "phase": record.phase_index, "n_phases": len(trainer.schedule),
            "level": record.phase.level, "iteration": record.iteration, "env_steps": record.env_steps,
            "iterations_done": trainer.iterations_done, "iterations_total": trainer.iterations_total,
            "success_rate": record.metrics.success_rate, "phase_done": record.phase_done,
        })
        if record.phase_done and self.on_checkpoint is not None:
            folder = pathlib.Path(self.model.checkpoint_dir)  # type: ignore[union-attr,attr-defined]
            self.on_checkpoint([folder / f"phase_{record.phase_index:02d}_level{record.phase.level}.zip",
                                folder / "latest.zip"])
        return True


def run_seed(task: SeedTask, report: Report, on_checkpoint: OnCheckpoint | None = None) -> dict[str, Any]:
    """Train ``task``'s seed to the end of its schedule and write its report; return its result.

    The result: ``status`` (``done``, ``failed`` or ``interrupted``), ``error`` (one line),
    ``start_phase``, ``phases_run``, ``n_phases``, ``env_steps`` and ``wall_seconds``. A failure's
    traceback goes to ``error.log`` in the seed's folder.
    """
    from sb3_hlsl.hlsl.hlsl import TrainingDivergedError

    started = time.perf_counter()
    result: dict[str, Any] = {"seed": task.seed, "status": "failed", "error": None, "start_phase": 0,
                              "phases_run": 0, "n_phases": 0, "env_steps": 0}
    model = None
    folder = pathlib.Path(task.folder)
    resume = task.resume and newest_checkpoint(folder) is not None
    try:
        model = open_run(folder, task.spec, resume=resume, force=not resume,
                         log=lambda line: report({"event": "log", "line": line}))
        trainer = model.trainer
        result.update(start_phase=trainer.phase_index, n_phases=len(trainer.schedule))
        report({"event": "start", "pid": os.getpid(), "start_phase": trainer.phase_index,
                "n_phases": len(trainer.schedule), "iterations_done": trainer.iterations_done,
                "iterations_total": trainer.iterations_total, "env_steps": model.num_timesteps})
        callbacks: list[BaseCallback] = [SeedProgress(report, on_checkpoint)]
        if task.callback is not None:
            callbacks.append(copy.deepcopy(task.callback))
        if not trainer.done:
            model.learn(callback=CallbackList(callbacks), reset_num_timesteps=not resume)
        finish_run(model, folder, task.spec)
        result["status"] = "done"
    except KeyboardInterrupt:
        result.update(status="interrupted", error="interrupted; resumable from checkpoints/interrupted.zip")
        interrupted = folder / CHECKPOINTS / "interrupted.zip"
        if on_checkpoint is not None and interrupted.is_file():
            on_checkpoint([interrupted])
    except TrainingDivergedError as err:
        result["error"] = f"training diverged: {str(err).splitlines()[0]}"
    except RunFolderError as err:
        result["error"] = str(err)
    except Exception as err:  # any crash is this seed's result, not the sweep's end
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        result["error"] = f"{type(err).__name__}: {first} (traceback in {folder.name}/error.log)"
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "error.log").write_text(traceback.format_exc())
    if model is not None:
        result["env_steps"] = int(model.num_timesteps)
        result["phases_run"] = model.trainer.phase_index - result["start_phase"]
    result["wall_seconds"] = time.perf_counter() - started
    return result
