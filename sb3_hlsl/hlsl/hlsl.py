"""HLSL as a Stable-Baselines3 algorithm: ``HLSL("CartPole-mod").learn()``.

The schedule engine (:class:`~sb3_hlsl.training.trainer.HLSLTrainer`) does the work; this class
gives it SB3's face: env handling, ``learn`` with callbacks, logger, progress bar and budgets,
the zip format for ``save``/``load`` (every level's weights, the optimiser and the schedule
position), per-phase checkpoints, and hierarchical ``predict``.

One SB3 "step" (``callback.on_step``) is one compression iteration: the only points where the
training state is consistent, so every callback (checkpoints included) sees a resumable model.
``num_timesteps`` counts primitive env steps sampled, as downstream PPO would.
"""

from __future__ import annotations

import copy
import functools
import io
import os
import pathlib
import sys
import tempfile
import time
import warnings
import zipfile
from collections.abc import Iterable, Sequence
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ProgressBarCallback
from stable_baselines3.common.logger import HParam, Image
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_hlsl.envs.batch import network_obs_indices
from sb3_hlsl.envs.cartpole_mod import CartPoleModEnv
from sb3_hlsl.hlsl.policies import HLSLPolicy, SkillState
from sb3_hlsl.model.config import HierarchyConfig
from sb3_hlsl.training.schedule import Phase, as_schedule, build_schedule, quick_schedule
from sb3_hlsl.training.settings import TrainSettings
from sb3_hlsl.training.trainer import HLSLTrainer, IterationRecord, TrainerHooks
from sb3_hlsl.training.vae import NonFiniteLossError

SelfHLSL = TypeVar("SelfHLSL", bound="HLSL")

#: settings of the "quick" schedule: a 5 x 5 grid and small data sets (under a minute on CartPole-mod)
QUICK_SETTINGS = {"grid_points_per_dim": 5, "primitive_random_sequences": 40, "bootstrap_buffer": 200}
_HIERARCHY_FIELDS = tuple(HierarchyConfig.__dataclass_fields__)
_SETTINGS_FIELDS = tuple(TrainSettings.__dataclass_fields__)


class TrainingDivergedError(RuntimeError):
    """The loss became NaN/inf. The model was rolled back to its last good safe point."""


class HLSLProgressBar(ProgressBarCallback):
    """SB3's progress bar, advanced to the env steps sampled (or the iterations run, with no budget)."""

    def _on_training_start(self) -> None:
        model: HLSL = self.model  # type: ignore[assignment]
        if model._budget is None:
            total, self._unit = model._iterations_left(), "iteration"
        else:
            total, self._unit = max(model._budget - model.num_timesteps, 1), "step"
        self._start = model._iterations_done() if self._unit == "iteration" else model.num_timesteps
        from tqdm.rich import tqdm

        self.pbar = tqdm(total=total, unit=self._unit)

    def _on_step(self) -> bool:
        model: HLSL = self.model  # type: ignore[assignment]
        now = model._iterations_done() if self._unit == "iteration" else model.num_timesteps
        self.pbar.update(max(now - self._start - self.pbar.n, 0))
        return True


class HLSL(BaseAlgorithm):
    """Hierarchical Latent Space Learning (B. Tsou): unsupervised discovery of a hierarchy of skills.

    Trains, with no reward, one recurrent VAE per level whose decoder is a skill policy
    pi_L(a | z, s); a level-L skill picks a level-(L-1) skill every ``chunk_length**(L-1)`` steps.
    Defaults are the paper's / reference implementation's values (spec sections 2-4).

    :param env: the environment (id, ``gym.Env`` or a VecEnv of one env); Discrete actions, flat
        Box observations. Its ``network_obs_indices`` attribute (if any) says which observation
        dimensions the networks see (CartPole-mod drops the cart position).
    :param policy: "MlpPolicy" (the only policy; ``HLSL("MlpPolicy", env)`` is also accepted).
    :param n_levels: number of latent levels (paper: 3).
    :param latent_dim: size of every latent code (paper: 2).
    :param encoder_hidden: hidden size of the layer-norm Bi-LSTM encoders (paper: 12).
    :param decoder_hidden: width of the decoder MLPs (paper: 50).
    :param decoder_layers: ReLU layers of the decoder MLPs (paper: 3).
    :param primitive_pairs: (state, action) pairs per primitive training sample (paper: 20).
    :param chunk_length: sub-skill period factor: z1 held 7 steps, z2 49 (paper: 7).
    :param n_chunks: sub-skills per top-level skill: level-2 skills last 70 steps, level 3 490 (paper: 10).
    :param code_scale: higher decoders output codes as ``code_scale * tanh`` (reference: 2.5).
    :param schedule: "default" (the reference's 19 phases for 3 levels, or the same shape for
        ``n_levels``), "quick" (every level, one short iteration per phase, a 5 x 5 grid: smoke
        tests and demos), or a list of :class:`~sb3_hlsl.training.schedule.Phase` (or dicts).
    :param n_cycles: full cycles per new top level in the "default" schedule (reference: 4).
    :param n_level2_cycles: primitive/level-2 cycles before level 3 in "default" (reference: 2).
    :param learning_rate: Adam learning rate (reference: 5e-3).
    :param batch_size: VAE minibatch size (reference: 8).
    :param grid_points_per_dim: percentile grid points per latent dimension (reference: 20 -> 400 skills).
    :param n_selected: skills selected per iteration (reference: the grid size).
    :param grad_clip_value: element-wise gradient clamp (reference: 100).
    :param grad_clip_norm: global gradient norm clip after the clamp (reference: 500).
    :param primitive_random_sequences: random-action sequences of the first primitive data (240).
    :param primitive_rounds: [skill, filler] rounds of the non-bootstrap primitive sampler (20).
    :param primitive_block: steps per block in that sampler (5).
    :param bootstrap_buffer: old-model steps per skill in the bootstrap primitive sampler (600).
    :param bootstrap_level2_share: share of skills bootstrapped on level 2 rather than the top (0.4).
    :param repulsion_prob: chance that a repulsion rollout replaces a sub-skill by N(0, I) (0.5).
    :param logistic_epochs_primitive: epochs on the four primitive sets while annealing (5).
    :param bootstrap_initial_epochs: epochs on the first bootstrapped primitive data (5).
    :param logistic_epochs_level: epochs of annealed level >= 2 iterations (8).
    :param argmax_percentile: length percentile of from-reset argmax rollouts kept (50).
    :param warm_percentile: length percentile kept for warm-up start variants, capped by the above (80).
    :param length_floor_ratio: selection length floor min(median, ratio * horizon) (5/7: 50 of 70, 350 of 490).
    :param selection_warmup_top_steps: old-model warm-up before bootstrapped selection rollouts (3 periods).
    :param warmup_top_steps: warm-up lengths of the bootstrap-level start variants (4 and 7 periods).
    :param fix_mask_padding: reference bug a fixed: padded positions masked out of the loss.
    :param fix_cap_edge_flips: reference bug b fixed: bootstrap edge flips capped at the edge slots.
    :param fix_full_grid_draws: reference bug d fixed: warm-up codes drawn over the full grid.
    :param fix_random_bootstrap_split: reference bug e fixed: random level-2 bootstrap split.
    :param skip_discarded_sampling: reference waste g fixed: no sampling of data that is thrown away.
    :param checkpoint_dir: folder for a checkpoint after every phase (``phase_XX_levelL.zip`` and
        ``latest.zip``), for the last good model on divergence and for an interrupted run. None:
        no per-phase checkpoints (an interrupt then saves ``hlsl_interrupted.zip`` in the cwd).
    :param log_gradient_steps: also write per-gradient-step scalars to TensorBoard (x = gradient step).
    :param tensorboard_log: TensorBoard log folder.
    :param verbose: 0 silent, 1 a line per iteration (and SB3's stdout logger), 2 debug.
    :param seed: seeds the run once (numpy, torch, env copies).
    :param device: torch device ("cpu" is right: the work is small sequential steps).
    """

    policy_aliases: ClassVar[dict[str, type[HLSLPolicy]]] = {"MlpPolicy": HLSLPolicy}  # type: ignore[assignment]
    policy: HLSLPolicy

    def __init__(
        self,
        env: GymEnv | str | None,
        policy: str | type[HLSLPolicy] = "MlpPolicy",
        n_levels: int = 3,
        latent_dim: int = 2,
        encoder_hidden: int = 12,
        decoder_hidden: int = 50,
        decoder_layers: int = 3,
        primitive_pairs: int = 20,
        chunk_length: int = 7,
        n_chunks: int = 10,
        code_scale: float = 2.5,
        schedule: str | Sequence[Phase | dict[str, Any]] = "default",
        n_cycles: int = 4,
        n_level2_cycles: int = 2,
        learning_rate: float = 5e-3,
        batch_size: int = 8,
        grid_points_per_dim: int | None = None,
        n_selected: int | None = None,
        grad_clip_value: float = 100.0,
        grad_clip_norm: float = 500.0,
        primitive_random_sequences: int | None = None,
        primitive_rounds: int = 20,
        primitive_block: int = 5,
        bootstrap_buffer: int | None = None,
        bootstrap_level2_share: float = 0.4,
        repulsion_prob: float = 0.5,
        logistic_epochs_primitive: int = 5,
        bootstrap_initial_epochs: int = 5,
        logistic_epochs_level: int = 8,
        argmax_percentile: float = 50.0,
        warm_percentile: float = 80.0,
        length_floor_ratio: float = 5.0 / 7.0,
        selection_warmup_top_steps: int = 3,
        warmup_top_steps: tuple[int, ...] = (4, 7),
        fix_mask_padding: bool = True,
        fix_cap_edge_flips: bool = True,
        fix_full_grid_draws: bool = True,
        fix_random_bootstrap_split: bool = True,
        skip_discarded_sampling: bool = True,
        checkpoint_dir: str | os.PathLike | None = None,
        log_gradient_steps: bool = True,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        _init_setup_model: bool = True,
    ) -> None:
        if isinstance(env, str) and env in self.policy_aliases and not (
            isinstance(policy, str) and policy in self.policy_aliases
        ):
            warnings.warn(
                f"HLSL takes the env first: HLSL(env, policy). Got HLSL({env!r}, {policy!r}); swapping them.",
                stacklevel=2,
            )
            env, policy = policy, env  # type: ignore[assignment]
        if isinstance(env, VecEnv) and env.num_envs != 1:
            raise ValueError(
                f"HLSL samples its own batched env copies; pass one env (or a VecEnv of one env), got {env.num_envs}"
            )
        _check_env_spaces(env)
        quick = isinstance(schedule, str) and schedule == "quick"
        args = locals()
        self.hierarchy_kwargs = {name: args[name] for name in _HIERARCHY_FIELDS}
        HierarchyConfig(**self.hierarchy_kwargs)  # validate early, with its messages
        self.settings_kwargs: dict[str, Any] = {name: args[name] for name in _SETTINGS_FIELDS}
        for name, paper_value in (("grid_points_per_dim", 20), ("primitive_random_sequences", 240),
                                  ("bootstrap_buffer", 600)):
            if self.settings_kwargs[name] is None:
                self.settings_kwargs[name] = QUICK_SETTINGS[name] if quick else paper_value
        self.settings_kwargs["warmup_top_steps"] = tuple(warmup_top_steps)
        TrainSettings(**self.settings_kwargs)
        self.schedule = resolve_schedule(schedule, n_levels, n_cycles, n_level2_cycles)
        self.checkpoint_dir = None if checkpoint_dir is None else str(checkpoint_dir)
        self.log_gradient_steps = log_gradient_steps
        self._budget: int | None = None
        super().__init__(
            policy=policy,  # type: ignore[arg-type]
            env=env,  # type: ignore[arg-type]
            learning_rate=learning_rate,
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=False,
            seed=seed,
        )
        if self.env is not None:
            _check_spaces(self.observation_space, self.action_space)
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ SB3 plumbing
    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        obs_indices = self._obs_indices()
        policy_kwargs = {"obs_indices": obs_indices, "hierarchy_config": self.hierarchy_kwargs, **self.policy_kwargs}
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **policy_kwargs
        )
        self.policy = self.policy.to(self.device)
        settings = TrainSettings(**self.settings_kwargs)
        self.settings_kwargs = settings.to_dict()  # canonical types (a loaded zip gives lists for tuples)
        self.trainer = HLSLTrainer(self.policy.hierarchy, self._env_template(), self.schedule, settings, seed=self.seed)

    def _obs_indices(self) -> tuple[int, ...] | None:
        saved = getattr(self, "obs_indices", None)
        if saved is not None:
            return tuple(saved)
        env = self.env
        if env is None:
            indices = None
        elif isinstance(env, DummyVecEnv):
            indices = network_obs_indices(env.envs[0])
        else:
            probe = gym.make(self._env_template())  # type: ignore[arg-type]
            indices = network_obs_indices(probe)
            probe.close()
        self.obs_indices = indices
        return indices

    def _env_template(self) -> gym.Env | str | None:
        """One env the batched samplers copy (CartPole-mod gets its fast NumPy twin)."""
        env = self.env
        if env is None:
            return None
        if isinstance(env, DummyVecEnv):
            inner = env.envs[0]
            base_spec = inner.unwrapped.spec
            if isinstance(inner.unwrapped, CartPoleModEnv) or base_spec is None:
                return inner  # CartPole-mod: copied into its NumPy twin; no spec: the adaptor says why
            # Copies come from the base env's spec: SB3's Monitor wrapper cannot be re-created from a spec.
            return functools.partial(gym.make, base_spec)  # type: ignore[return-value]
        spec = env.get_attr("spec")[0]
        if spec is None:
            raise ValueError("HLSL needs an env made with gym.make (a spec) when it is inside a subprocess VecEnv")
        return spec.id

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "trainer"], []

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_safe_state", "_budget"]

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        _check_env_spaces(env)
        super().set_env(env, force_reset)
        self.trainer.env_template = self._env_template()
        self.trainer._envs.clear()

    # ------------------------------------------------------------------ learn
    def learn(  # type: ignore[override]
        self: SelfHLSL,
        total_timesteps: int | None = None,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "HLSL",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfHLSL:
        """Train the skill hierarchy.

        :param total_timesteps: primitive env steps to sample; None runs the whole schedule. Training
            stops at the first safe point (end of an iteration) past the budget; call
            ``learn(..., reset_num_timesteps=False)`` to continue the schedule from there.
        :param reset_num_timesteps: True starts the schedule from its first phase (on the current
            weights) with ``num_timesteps`` = 0; False continues where the last run stopped.
        :param log_interval: dump the logger every ``log_interval`` iterations.
        """
        if self.env is None or self.trainer.env_template is None:
            raise ValueError("this model has no env: pass one to HLSL.load(path, env=...) or call set_env(env)")
        if total_timesteps is not None and total_timesteps < 0:
            raise ValueError(f"total_timesteps must be >= 0 or None, got {total_timesteps}")
        if reset_num_timesteps:
            self.trainer.restart()
        elif self.trainer.done:
            warnings.warn("the schedule has already run to its end; nothing to continue", stacklevel=2)
        self.num_timesteps = self.trainer.env_steps
        budget = None if total_timesteps is None else int(total_timesteps)
        sb3_total = budget if budget is not None else max(self.trainer.env_steps, 1)
        total, callback = self._setup_learn(sb3_total, callback, reset_num_timesteps, tb_log_name, False)
        if not reset_num_timesteps:
            self.num_timesteps = self.trainer.env_steps
        self._budget = None if budget is None else self.num_timesteps + budget
        if progress_bar:
            bar = HLSLProgressBar()
            callback = CallbackList([callback, bar])
            callback.init_callback(self)
        callback.on_training_start(locals(), globals())
        hooks = _SB3Hooks(self, callback, log_interval)
        self._log_hparams()
        self._snapshot()
        try:
            while not self.trainer.done and (self._budget is None or self.num_timesteps < self._budget):
                callback.on_rollout_start()
                try:
                    self.trainer.run_iteration(hooks)
                except NonFiniteLossError as exc:
                    path = self._restore_snapshot_and_save("last_good")
                    raise TrainingDivergedError(
                        f"{exc}. The model was rolled back to the last completed iteration"
                        + (f" and saved to {path}" if path else "")
                        + "; try a lower learning_rate or another seed."
                    ) from exc
                callback.on_rollout_end()
                self._snapshot()
                if hooks.stop:
                    break
        except KeyboardInterrupt:
            path = self._restore_snapshot_and_save("interrupted")
            print(f"\nHLSL: interrupted; the last completed iteration was saved to {path}. "
                  "Resume with HLSL.load(path, env=...).learn(reset_num_timesteps=False).", file=sys.stderr)
            raise
        finally:
            self._budget = None
        callback.on_training_end()
        return self

    # ------------------------------------------------------------------ safe points
    def _snapshot(self) -> None:
        """Keep the last safe point in memory: an interrupt or a divergence rolls back to it."""
        self._safe_state = {
            "policy": copy.deepcopy(self.policy.state_dict()),
            "trainer": copy.deepcopy(self.trainer.state_dict()),
            "num_timesteps": self.num_timesteps,
        }

    def _restore_snapshot_and_save(self, name: str) -> str | None:
        state = getattr(self, "_safe_state", None)
        if state is not None:
            self.policy.load_state_dict(state["policy"])
            self.trainer.load_state_dict(state["trainer"])
            self.num_timesteps = state["num_timesteps"]
        folder = self.checkpoint_dir or (os.getcwd() if name == "interrupted" else None)
        if folder is None:
            return None
        path = os.path.join(folder, f"{name}.zip" if self.checkpoint_dir else f"hlsl_{name}.zip")
        self.save(path)
        return path

    def _checkpoint_phase(self, record: IterationRecord) -> None:
        if self.checkpoint_dir is None:
            return
        name = f"phase_{record.phase_index:02d}_level{record.phase.level}.zip"
        self.save(os.path.join(self.checkpoint_dir, name))
        self.save(os.path.join(self.checkpoint_dir, "latest.zip"))

    def _iterations_done(self) -> int:
        t = self.trainer
        return sum(p.iterations for p in t.schedule[: t.phase_index]) + t.iteration

    def _iterations_left(self) -> int:
        return sum(p.iterations for p in self.trainer.schedule) - self._iterations_done()

    # ------------------------------------------------------------------ logging
    def _log_hparams(self) -> None:
        hparams: dict[str, Any] = {**self.hierarchy_kwargs}
        for key, value in self.settings_kwargs.items():
            hparams[key] = value if isinstance(value, bool | int | float | str) else str(value)
        hparams["n_phases"] = len(self.schedule)
        self.logger.record(
            "hparams",
            HParam(hparams, {"metrics/success_rate": 0.0, "metrics/median_length": 0.0}),
            exclude=("stdout", "log", "json", "csv"),
        )

    def dump_logs(self) -> None:
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/fps", int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed))
        self.logger.dump(step=self.num_timesteps)

    # ------------------------------------------------------------------ acting
    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: SkillState | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
        skill: np.ndarray | None = None,
        level: int | None = None,
    ) -> tuple[np.ndarray, SkillState]:
        """Primitive actions of the hierarchy (see :meth:`HLSLPolicy.predict`); argmax by default."""
        return self.policy.predict(observation, state, episode_start, deterministic, skill=skill, level=level)

    @property
    def hierarchy(self):
        """The trained :class:`~sb3_hlsl.model.hierarchy.SkillHierarchy`."""
        return self.policy.hierarchy

    @property
    def n_levels(self) -> int:
        return self.policy.hierarchy.n_levels

    # ------------------------------------------------------------------ save / load
    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """Save to SB3's zip format, atomically: written to a temporary file, then renamed."""
        if isinstance(path, io.BufferedIOBase):
            super().save(path, exclude, include)
            return
        target = pathlib.Path(path)
        if target.suffix == "":
            target = target.with_suffix(".zip")
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}-", suffix=".zip", dir=target.parent)
        os.close(fd)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes owner-only files; a model is an ordinary file
        try:
            super().save(tmp, exclude, include)
            os.replace(tmp, target)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfHLSL],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: torch.device | str = "cpu",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfHLSL:
        """Load an HLSL zip; ``env`` is only needed to continue training."""
        check_hlsl_zip(path)
        return super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)


class _SB3Hooks(TrainerHooks):
    """Turns the engine's reports into SB3 logger records, callback calls and checkpoints."""

    def __init__(self, model: HLSL, callback: BaseCallback, log_interval: int) -> None:
        self.model = model
        self.callback = callback
        self.log_interval = max(int(log_interval), 1)
        self.stop = False
        self.iterations = 0
        self.writer = None
        if model.log_gradient_steps:
            from stable_baselines3.common.logger import TensorBoardOutputFormat

            for fmt in model.logger.output_formats:
                if isinstance(fmt, TensorBoardOutputFormat):
                    self.writer = fmt.writer

    def on_env_steps(self, total_env_steps: int) -> None:
        self.model.num_timesteps = total_env_steps

    def on_gradient_step(self, level: int, scalars: dict[str, float]) -> None:
        self.model._n_updates += 1
        for key, value in scalars.items():
            self.model.logger.record_mean(f"train/level_{level}/{key}", value)
        if self.writer is not None:
            step = self.model.trainer.gradient_steps
            for key in ("elbo", "reconstruction", "kl", "beta", "grad_norm"):
                self.writer.add_scalar(f"gradient_step/level_{level}/{key}", scalars[key], step)

    def on_iteration_end(self, record: IterationRecord) -> None:
        model, logger = self.model, self.model.logger
        level = record.phase.level
        model.num_timesteps = record.env_steps
        logger.record("train/level", level)
        logger.record("train/phase", record.phase_index)
        logger.record("train/iteration", record.iteration)
        logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
        for key, value in record.kept.items():
            logger.record(f"data/level_{level}/{key}", value)
        logger.record(f"data/level_{level}/n_selected", record.n_selected)
        logger.record(f"data/level_{level}/epochs", record.epochs)
        for key, value in record.metrics.to_dict().items():
            if key != "level":
                logger.record(f"metrics/level_{level}/{key}", value)
        logger.record("time/sampling_seconds", record.sampling_seconds)
        logger.record("time/training_seconds", record.training_seconds)
        try:
            from sb3_hlsl.evaluation.latent_map import latent_map_image

            image = latent_map_image(
                record.grid_mu, record.grid_logvar, record.grid_lengths, record.metrics.max_length,
                title=f"level {level}, phase {record.phase_index}, iteration {record.iteration}",
            )
            logger.record(f"latent_grid/level_{level}", Image(image, "HWC"), exclude=("stdout", "log", "json", "csv"))
        except gym.error.DependencyNotInstalled:
            pass
        if model.verbose >= 1:
            print(
                f"HLSL level {level} phase {record.phase_index:2d} iteration {record.iteration} | "
                f"loss {record.train.loss:9.3f} kl {record.train.kl:7.3f} beta {record.train.beta:.3f} | "
                f"median length {record.metrics.median_length:6.1f}/{record.metrics.max_length} | "
                f"{record.sampling_seconds + record.training_seconds:6.1f}s",
                flush=True,
            )
        self.iterations += 1
        if self.iterations % self.log_interval == 0 or record.schedule_done:
            model.dump_logs()
        if record.phase_done:
            model._checkpoint_phase(record)
        self.callback.update_locals({"record": record})
        if not self.callback.on_step():
            self.stop = True


def resolve_schedule(
    schedule: str | Sequence[Phase | dict[str, Any]], n_levels: int, n_cycles: int = 4, n_level2_cycles: int = 2
) -> list[Phase]:
    """A schedule name or a list of phases -> a validated list of phases."""
    if isinstance(schedule, str):
        if schedule == "default":
            return build_schedule(n_levels, n_cycles, n_level2_cycles)
        if schedule == "quick":
            return quick_schedule(n_levels)
        raise ValueError(f"unknown schedule {schedule!r}: use 'default', 'quick' or a list of Phase entries")
    if not isinstance(schedule, Sequence):
        raise TypeError(f"schedule must be a name or a list of phases, got {type(schedule).__name__}")
    return as_schedule(list(schedule), n_levels)  # type: ignore[arg-type]


def _check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    if not isinstance(action_space, spaces.Discrete):
        raise ValueError(
            f"HLSL needs a Discrete action space (its primitive skills are categorical policies), got {action_space}. "
            "For continuous control, discretise the actions with a wrapper."
        )
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise ValueError(
            f"HLSL needs a flat Box observation space, got {observation_space}. "
            "Flatten it (e.g. gymnasium.wrappers.FlattenObservation) first."
        )


def _check_env_spaces(env: Any) -> None:
    if env is None or isinstance(env, str):
        if isinstance(env, str):
            try:
                spec = gym.spec(env)
            except gym.error.Error as exc:
                raise ValueError(f"unknown env id {env!r}: {exc}") from None
            del spec
        return
    if isinstance(env, gym.Env | VecEnv):
        _check_spaces(env.observation_space, env.action_space)


def check_hlsl_zip(path: str | pathlib.Path | io.BufferedIOBase) -> None:
    """Clear errors for paths that are not HLSL models, before SB3 tries to unpickle them."""
    if isinstance(path, io.BufferedIOBase):
        return
    p = pathlib.Path(path)
    if not p.exists() and p.suffix == "" and p.with_suffix(".zip").exists():
        p = p.with_suffix(".zip")
    if not p.exists():
        raise FileNotFoundError(f"no HLSL model at {str(path)!r}")
    if not zipfile.is_zipfile(p):
        raise ValueError(f"{str(path)!r} is not a zip file; HLSL models are saved with model.save('name.zip')")
    with zipfile.ZipFile(p) as archive:
        names = set(archive.namelist())
        if "data" not in names:
            raise ValueError(f"{str(path)!r} is not a Stable-Baselines3 model zip (no 'data' entry)")
        if "trainer.pth" not in names or "policy.pth" not in names:
            raise ValueError(
                f"{str(path)!r} is a Stable-Baselines3 zip but not an HLSL model (it has {sorted(names)}); "
                "load it with the algorithm class that saved it"
            )
