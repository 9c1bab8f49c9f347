"""How HLSL's training loop meets SB3: its progress bar, and the hooks that turn engine reports into SB3 events.

:meth:`~sb3_hlsl.training.trainer.HLSLTrainer.run` is the one training loop. ``HLSL.learn``
drives it through :class:`SB3Hooks`: every iteration opens with ``callback.on_rollout_start``,
every gradient step feeds SB3's logger, and every iteration end (a safe point) logs, checkpoints,
snapshots the model and calls ``callback.on_step`` (False stops training there), so an interrupt
or a divergence rolls back to a resumable state. ``num_timesteps`` counts primitive env steps.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback
from stable_baselines3.common.logger import Image, TensorBoardOutputFormat

from sb3_hlsl.training.trainer import IterationRecord, TrainerHooks

if TYPE_CHECKING:
    from sb3_hlsl.hlsl.hlsl import HLSL

__all__ = ["HLSLProgressBar", "IterationPrinter", "SB3Hooks", "iteration_line"]

#: the per-gradient-step scalars written to TensorBoard with ``log_gradient_steps`` (x = gradient step)
GRADIENT_STEP_KEYS = ("elbo", "reconstruction", "kl", "beta", "grad_norm")


def iteration_line(record: IterationRecord) -> str:
    """One line about a finished iteration: what ``verbose=1`` and ``sb3-hlsl train --no-progress`` print."""
    m = record.metrics
    return (
        f"HLSL level {record.phase.level} phase {record.phase_index:2d} iteration {record.iteration} | "
        f"loss {record.train.loss:9.3f} kl {record.train.kl:7.3f} beta {record.train.beta:.3f} | "
        f"median length {m.median_length:6.1f}/{m.horizon} success {m.success_rate:5.1%} | "
        f"env steps {record.env_steps} | {record.sampling_seconds + record.training_seconds:6.1f}s"
        + (" | undone by an extension" if record.undone else "")
        + (" | phase restarted by an extension" if record.restarted else "")
    )


class IterationPrinter(BaseCallback):
    """Prints :func:`iteration_line` after every iteration (a progress report without tqdm/rich)."""

    def _on_step(self) -> bool:
        record = self.locals.get("record")
        if record is not None:
            print(iteration_line(record), flush=True)
        return True


class HLSLProgressBar(ProgressBarCallback):
    """SB3's progress bar, advanced to the env steps sampled (or the iterations run, with no budget).

    :param budget_end: the ``num_timesteps`` at which ``learn`` stops, or None for the whole schedule.
    """

    def __init__(self, budget_end: int | None = None) -> None:
        super().__init__()
        self.budget_end = budget_end

    def _on_training_start(self) -> None:
        from tqdm.rich import tqdm

        trainer = cast("HLSL", self.model).trainer
        if self.budget_end is None:
            self._unit = "iteration"
            total, self._start = trainer.iterations_total - trainer.iterations_done, trainer.iterations_done
        else:
            self._unit = "step"
            total, self._start = max(self.budget_end - self.model.num_timesteps, 1), self.model.num_timesteps
        self.pbar = tqdm(total=total, unit=self._unit)

    def _on_step(self) -> bool:
        trainer = cast("HLSL", self.model).trainer
        now = trainer.iterations_done if self._unit == "iteration" else self.model.num_timesteps
        self.pbar.update(max(now - self._start - self.pbar.n, 0))
        return True


class SB3Hooks(TrainerHooks):
    """Turns the engine's reports into SB3 logger records, callback calls, checkpoints and safe-point snapshots.

    :param model: the HLSL model being trained.
    :param callback: the (already initialised) SB3 callback of this ``learn`` call.
    :param log_interval: dump the logger every ``log_interval`` iterations.
    :param budget_end: stop at the first safe point where ``num_timesteps`` reaches it (None: no budget).
    """

    def __init__(self, model: HLSL, callback: BaseCallback, log_interval: int, budget_end: int | None) -> None:
        self.model = model
        self.callback = callback
        self.log_interval = max(int(log_interval), 1)
        self.budget_end = budget_end
        self.callback_stopped = False
        self.iterations = 0
        tensorboard = [fmt for fmt in model.logger.output_formats if isinstance(fmt, TensorBoardOutputFormat)]
        # The latent-map image costs about 0.1 s to draw: only when TensorBoard will show it.
        self.draw_latent_map = bool(tensorboard)
        self.writer: Any = tensorboard[0].writer if tensorboard and model.log_gradient_steps else None
        # A model saved before the option existed has no attribute: it gets the default (on).
        self.measure_repertoire = bool(tensorboard) and getattr(model, "log_repertoire", True)
        self.expressivity_tasks = _expressivity_tasks(model) if tensorboard else ()
        self._primitive_returns: dict[str, float] = {}  # the yardstick: measured once per learn() call

    def stop_requested(self) -> bool:
        budget_spent = self.budget_end is not None and self.model.num_timesteps >= self.budget_end
        return self.callback_stopped or budget_spent

    def on_iteration_start(self) -> None:
        self.callback.on_rollout_start()

    def on_gradient_step(self, level: int, scalars: dict[str, float]) -> None:
        self.model.on_gradient_update()
        for key, value in scalars.items():
            self.model.logger.record_mean(f"train/level_{level}/{key}", value)
        if self.writer is not None:
            step = self.model.trainer.gradient_steps
            for key in GRADIENT_STEP_KEYS:
                self.writer.add_scalar(f"gradient_step/level_{level}/{key}", scalars[key], step)

    def on_iteration_end(self, record: IterationRecord) -> None:
        model = self.model
        self._log(record)
        if model.verbose >= 1:
            print(iteration_line(record), flush=True)
        self.iterations += 1
        if self.iterations % self.log_interval == 0 or record.schedule_done:
            model.dump_logs()
        # The safe point comes before the callback: an interrupt inside it must not roll back past a
        # checkpoint already written (interrupted.zip would then be older than latest.zip).
        model.on_safe_point(record)
        self.callback.update_locals({"record": record})
        if not self.callback.on_step():
            self.callback_stopped = True
        self.callback.on_rollout_end()

    def _log_repertoire(self, level: int) -> None:
        """The phase's level, measured as ``sb3-hlsl report`` does (its own seeded envs and generators)."""
        import math

        from sb3_hlsl.evaluation.repertoire import ProbeConfig, repertoire_metrics

        env = self.model.trainer.env_template
        if env is None:  # training needs an env, so this cannot happen mid-learn
            return
        measured = repertoire_metrics(self.model.hierarchy, level, env, ProbeConfig(seed=0))
        for key, value in measured.to_dict().items():
            if key not in ("level", "horizon", "n_skills_probed", "n_starts") and math.isfinite(value):
                self.model.logger.record(f"repertoire/level_{level}/{key}", value)

    def _log_expressivity(self, trained_levels: int) -> None:
        """Skill expressivity of every level trained so far (issue 23's yardstick), one episode per task.

        All levels, not only the phase's: a primitive-retraining phase can break the levels above it.
        """
        from sb3_hlsl.planning import skill_expressivity

        measured = skill_expressivity(self.model.hierarchy, levels=range(1, trained_levels + 1),
                                      tasks=self.expressivity_tasks, n_episodes=1,
                                      primitive_returns=self._primitive_returns or None)
        for name, entry in measured["tasks"].items():
            self._primitive_returns[name] = entry["primitive_return"]
        for level, shares in measured["levels"].items():
            for name, share in shares.items():
                if share is not None:
                    self.model.logger.record(f"expressivity/level_{level}/{name}", share)
        self.model.logger.record("time/expressivity_seconds", measured["seconds"])

    def _log(self, record: IterationRecord) -> None:
        model, logger = self.model, self.model.logger
        level = record.phase.level
        logger.record("train/level", level)
        logger.record("train/phase", record.phase_index)
        logger.record("train/iteration", record.iteration)
        logger.record("train/n_updates", model.n_updates, exclude="tensorboard")
        for key, value in record.kept.items():
            logger.record(f"data/level_{level}/{key}", value)
        logger.record(f"data/level_{level}/n_selected", record.n_selected)
        logger.record(f"data/level_{level}/epochs", record.epochs)
        for key, value in record.metrics.to_dict().items():
            if key != "level":
                logger.record(f"metrics/level_{level}/{key}", value)
        for key, value in record.extension_scalars.items():
            logger.record(f"extensions/{key}", value)
        if record.phase_done and self.measure_repertoire:
            self._log_repertoire(level)
        if record.phase_done and self.expressivity_tasks:
            from sb3_hlsl.training.schedule import top_level_trained

            self._log_expressivity(top_level_trained(model.trainer.schedule, record.phase_index))
        logger.record("time/sampling_seconds", record.sampling_seconds)
        logger.record("time/training_seconds", record.training_seconds)
        if not self.draw_latent_map:
            return
        try:
            from sb3_hlsl.evaluation.latent_map import latent_map_image

            image = latent_map_image(
                record.grid_mu, record.grid_logvar, record.grid_lengths, record.metrics.horizon,
                title=f"level {level}, phase {record.phase_index}, iteration {record.iteration}",
            )
            logger.record(f"latent_grid/level_{level}", Image(image, "HWC"), exclude=("stdout", "log", "json", "csv"))
        except gym.error.DependencyNotInstalled:
            pass


def _expressivity_tasks(model: Any) -> tuple[str, ...]:
    """The tasks ``HLSL(log_expressivity=...)`` asks for; () when off or when the env is not CartPole-mod."""
    wanted = getattr(model, "log_expressivity", False)
    if not wanted:
        return ()
    from sb3_hlsl.envs.cartpole_mod import CartPoleModEnv
    from sb3_hlsl.planning.expressivity import DEFAULT_EXPRESSIVITY_TASKS

    base = model.env.envs[0].unwrapped if hasattr(model.env, "envs") else None
    if not isinstance(base, CartPoleModEnv):
        return ()
    return DEFAULT_EXPRESSIVITY_TASKS if wanted is True else tuple(wanted)
