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
from collections.abc import Iterable, Sequence
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.logger import HParam
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_hlsl.envs.cartpole_mod import CartPoleModEnv
from sb3_hlsl.envs.descriptor import env_descriptor
from sb3_hlsl.extensions import Extension, extensions_from_config, extensions_to_config, split_legacy_settings
from sb3_hlsl.extensions.recipes import RECOMMENDED, recommended_extensions, wants_recipe
from sb3_hlsl.hlsl.callbacks import HLSLProgressBar, SB3Hooks
from sb3_hlsl.hlsl.checks import check_env_spaces, check_hlsl_zip, check_spaces
from sb3_hlsl.hlsl.config import flat_form_doc, resolve_configs
from sb3_hlsl.hlsl.policies import HLSLPolicy, SkillState
from sb3_hlsl.model.config import HierarchyConfig
from sb3_hlsl.training.schedule import Phase, ScheduleConfig, as_schedule_config, resolve_schedule
from sb3_hlsl.training.settings import TrainSettings
from sb3_hlsl.training.trainer import HLSLTrainer, IterationRecord
from sb3_hlsl.training.vae import NonFiniteLossError

SelfHLSL = TypeVar("SelfHLSL", bound="HLSL")



class TrainingDivergedError(RuntimeError):
    """The loss became NaN/inf. The model was rolled back to its last good safe point."""


class HLSL(BaseAlgorithm):
    """Hierarchical Latent Space Learning (B. Tsou): unsupervised discovery of a hierarchy of skills.

    Trains, with no reward, one recurrent VAE per level whose decoder is a skill policy
    pi_L(a | z, s); a level-L skill picks a level-(L-1) skill every ``chunk_length**(L-1)`` steps.
    Every default is the paper's / reference implementation's value (docs/algorithm.md), but one:
    on CartPole-mod's default schedule the model trains with a measured recipe of two extensions
    (``extensions``); ``extensions=None`` trains the paper's algorithm.

    The hyper-parameters have one home each: the architecture in
    :class:`~sb3_hlsl.model.config.HierarchyConfig`, the algorithm in
    :class:`~sb3_hlsl.training.settings.TrainSettings`. Pass them as objects
    (``HLSL(env, hierarchy=HierarchyConfig(n_levels=2), settings=TrainSettings(batch_size=16))``)
    or flat, by field name, as SB3 and rl-zoo3 pass hyper-parameters
    (``HLSL(env, n_levels=2, batch_size=16)``); the fields are listed below.

    :param env: the environment (id, ``gym.Env`` or a VecEnv of one env); Discrete actions, flat
        Box observations. Its ``hlsl_descriptor`` (:class:`~sb3_hlsl.envs.EnvDescriptor`, if it
        declares one) says which observation dimensions the networks see (CartPole-mod hides the
        cart position) and where position and pole angle live for the metrics and pictures.
    :param policy: "MlpPolicy" (the only policy; ``HLSL("MlpPolicy", env)`` is also accepted).
    :param hierarchy: the architecture; None: the paper's, with the flat fields given.
    :param settings: the algorithm's hyper-parameters; None: the paper's (the quick schedule's
        small grid and data sets with ``schedule="quick"``), with the flat fields given.
    :param schedule: "default" (the reference's 19 phases for 3 levels, or the same shape for
        ``n_levels``), "quick" (every level, one short iteration per phase, a 5 x 5 grid: smoke
        tests and demos), a :class:`~sb3_hlsl.training.schedule.ScheduleConfig` (a named schedule
        with its knobs, e.g. ``ScheduleConfig("default", n_cycles=2)``) or a list of
        :class:`~sb3_hlsl.training.schedule.Phase` (or dicts).
    :param extensions: options beyond the paper (:mod:`sb3_hlsl.extensions`), e.g.
        ``[FreeBits(1.0, top_level=2), CompositionGuard(0.5)]`` (or their config dicts); saved with the
        model. "recommended" (the default): the env's measured recipe
        (:func:`~sb3_hlsl.extensions.recommended_extensions`): on CartPole-mod's default schedule the
        composition guard on both measures and the best phase with survival (issue 23,
        docs/upper-levels.md), elsewhere none. None (or ``[]``): the paper's algorithm.
    :param checkpoint_dir: folder for a checkpoint after every phase (``phase_XX_levelL.zip`` and
        ``latest.zip``), for the last good model on divergence and for an interrupted run. None:
        no per-phase checkpoints (an interrupt then saves ``hlsl_interrupted.zip`` in the cwd).
    :param log_gradient_steps: also write per-gradient-step scalars to TensorBoard (x = gradient step).
    :param log_repertoire: at the end of every phase, measure the trained level's skill repertoire
        (:mod:`sb3_hlsl.evaluation.repertoire`: distinguishable skills, latent-dimension usage,
        survival from reset and warm states, consistency, steadiness; 0.1-3 s a phase) and write it
        to TensorBoard as ``repertoire/level_L/*``. Only with a TensorBoard log; it draws no random
        numbers from training's generators, so training is the same with or without it.
    :param log_expressivity: at the end of every phase, measure the skill expressivity of every level
        trained so far (:func:`~sb3_hlsl.planning.skill_expressivity`: the planner's return over the
        level's skills as a share of the planner over primitive actions, one episode per task) and
        write it to TensorBoard as ``expressivity/level_L/<task>``. True: the tasks "hold",
        "goto+10" and "goto-10"; a sequence: those tasks. Off by default (3-25 s a phase);
        CartPole-mod only (the planner's tasks are its); only with a TensorBoard log. It draws no
        random numbers from training's generators.
    :param tensorboard_log: TensorBoard log folder.
    :param policy_kwargs: extra keyword arguments of the policy.
    :param verbose: 0 silent, 1 a line per iteration (and SB3's stdout logger), 2 debug.
    :param seed: seeds the run once (numpy, torch, env copies, ``predict``'s prior draws).
    :param device: torch device ("cpu" is right: the work is small sequential steps).
    :param n_threads: torch CPU threads while ``learn`` runs (the caller's setting is restored
        afterwards, also on error); None leaves torch's setting alone. Default 1: the steps are
        too small to split, and a second thread only adds contention (docs/benchmarks.md).
    :param kwargs: the flat form: any field of ``HierarchyConfig`` or ``TrainSettings`` by name.
    """

    policy_aliases: ClassVar[dict[str, type[HLSLPolicy]]] = {"MlpPolicy": HLSLPolicy}  # type: ignore[assignment]
    policy: HLSLPolicy

    def __init__(
        self,
        env: GymEnv | str | None,
        policy: str | type[HLSLPolicy] = "MlpPolicy",
        hierarchy: HierarchyConfig | None = None,
        settings: TrainSettings | None = None,
        schedule: str | ScheduleConfig | Sequence[Phase | dict[str, Any]] = "default",
        extensions: str | Sequence[Extension | dict[str, Any]] | None = RECOMMENDED,
        checkpoint_dir: str | os.PathLike | None = None,
        log_gradient_steps: bool = True,
        log_repertoire: bool = True,
        log_expressivity: bool | Sequence[str] = False,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        n_threads: int | None = 1,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        if n_threads is not None and (not isinstance(n_threads, int) or isinstance(n_threads, bool) or n_threads < 1):
            raise ValueError(f"n_threads must be a positive integer or None (torch's setting), got {n_threads!r}")
        self.n_threads = n_threads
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
        check_env_spaces(env)
        schedule_config = as_schedule_config(schedule)
        quick = schedule_config is not None and schedule_config.name == "quick"
        hierarchy_config, train_settings = resolve_configs(hierarchy, settings, kwargs, quick)
        # Saved in the zip as plain dicts (JSON, readable without this package); a loaded model
        # rebuilds its TrainSettings from them in _setup_model, a new one uses this object.
        self.hierarchy_kwargs: dict[str, Any] = hierarchy_config.to_dict()
        self.settings_kwargs: dict[str, Any] = train_settings.to_dict()
        # Only for a model set up here: SB3's load builds a bare model (_init_setup_model=False) and
        # overwrites the dicts afterwards, so its settings must come from them.
        self._new_settings: TrainSettings | None = train_settings if _init_setup_model else None
        self.schedule = resolve_schedule(schedule, hierarchy_config.n_levels)
        recipe = wants_recipe(extensions)
        # Saved in the zip as config dicts; the trainer builds the extension objects from them.
        # The recipe is resolved below, once the env is wrapped (a loaded model's come from its zip).
        self.extensions_config: list[dict[str, Any]] = (
            [] if recipe else extensions_to_config(extensions_from_config(extensions))  # type: ignore[arg-type]
        )
        self.checkpoint_dir = None if checkpoint_dir is None else str(checkpoint_dir)
        self.log_gradient_steps = log_gradient_steps
        self.log_repertoire = log_repertoire
        if not isinstance(log_expressivity, bool):
            from sb3_hlsl.planning.expressivity import EXPRESSIVITY_TASKS

            unknown = [t for t in log_expressivity if t not in EXPRESSIVITY_TASKS]
            if unknown or isinstance(log_expressivity, str):
                raise ValueError(f"log_expressivity takes True or a list of task names from "
                                 f"{sorted(EXPRESSIVITY_TASKS)}, got {log_expressivity!r}")
            log_expressivity = list(log_expressivity)
        self.log_expressivity = log_expressivity
        super().__init__(
            policy=policy,  # type: ignore[arg-type]
            env=env,  # type: ignore[arg-type]
            learning_rate=train_settings.learning_rate,
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=False,
            seed=seed,
        )
        if self.env is not None:
            check_spaces(self.observation_space, self.action_space)
        #: the registered id of the env the model was trained on (saved; what ``sb3-hlsl report`` measures on)
        self.train_env_id: str | None = _registered_id(self.env)
        if _init_setup_model and recipe:
            self.extensions_config = extensions_to_config(
                recommended_extensions(self._env_template(), hierarchy_config.n_levels, schedule)
            )
        if _init_setup_model:
            self._setup_model()

    @property
    def num_timesteps(self) -> int:  # type: ignore[override]
        """Primitive env steps sampled in the current schedule run: the trainer's count, the one source."""
        trainer = self.__dict__.get("trainer")
        return 0 if trainer is None else trainer.env_steps

    @num_timesteps.setter
    def num_timesteps(self, value: int) -> None:
        # SB3 assigns it (0 in __init__, and in _setup_learn when a run restarts, after trainer.restart()).
        trainer = self.__dict__.get("trainer")
        if trainer is not None:
            trainer.env_steps = int(value)

    @property
    def hierarchy_config(self) -> HierarchyConfig:
        """The architecture this model was built with."""
        return self.policy.hierarchy.config

    @property
    def train_settings(self) -> TrainSettings:
        """The algorithm's hyper-parameters this model trains with."""
        return self.trainer.settings

    @property
    def extensions(self) -> list[Extension]:
        """The options beyond the paper this model trains with (the trainer's objects, in order)."""
        return list(self.trainer.extensions)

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
        self.policy.seed_prior(self.seed)
        # A zip saved before the options became extensions keeps them among the settings.
        settings_fields, legacy_extensions = split_legacy_settings(self.settings_kwargs)
        settings = self.__dict__.pop("_new_settings", None) or TrainSettings(**settings_fields)
        self.settings_kwargs = settings.to_dict()  # canonical types (a loaded zip gives lists for tuples)
        self.extensions_config = [*getattr(self, "extensions_config", []), *legacy_extensions]
        self.trainer = HLSLTrainer(
            self.policy.hierarchy, self._env_template(), self.schedule, settings, seed=self.seed,
            extensions=self.extensions_config,
        )

    def _obs_indices(self) -> tuple[int, ...] | None:
        saved = getattr(self, "obs_indices", None)
        if saved is not None:
            return tuple(saved)
        env = self.env
        if env is None:
            indices = None
        elif isinstance(env, DummyVecEnv):
            indices = env_descriptor(env.envs[0]).network_obs_indices
        else:
            indices = env_descriptor(self._env_template()).network_obs_indices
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
        return [*super()._excluded_save_params(), "_safe_state", "_new_settings"]

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        check_env_spaces(env)
        super().set_env(env, force_reset)
        self.trainer.set_env(self._env_template())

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
        budget_end = None if total_timesteps is None else self.num_timesteps + int(total_timesteps)
        sb3_total = int(total_timesteps) if total_timesteps is not None else max(self.num_timesteps, 1)
        _, callback = self._setup_learn(sb3_total, callback, reset_num_timesteps, tb_log_name, False)
        if progress_bar:
            callback = CallbackList([callback, HLSLProgressBar(budget_end)])
            callback.init_callback(self)
        # What SB3's own algorithms hand their callbacks at training start (they pass locals()).
        callback.on_training_start({"self": self, "total_timesteps": total_timesteps, "callback": callback}, globals())
        self._log_hparams()
        self._snapshot()
        caller_threads = torch.get_num_threads()
        if self.n_threads is not None:
            torch.set_num_threads(self.n_threads)
        try:
            self.trainer.run(SB3Hooks(self, callback, log_interval, budget_end))
        except NonFiniteLossError as exc:
            path = self._restore_snapshot_and_save("last_good")
            raise TrainingDivergedError(
                f"{exc}. The model was rolled back to the last completed iteration"
                + (f" and saved to {path}" if path else "")
                + "; try a lower learning_rate or another seed."
            ) from exc
        except KeyboardInterrupt:
            path = self._restore_snapshot_and_save("interrupted")
            print(f"\nHLSL: interrupted; the last completed iteration was saved to {path}. "
                  "Resume with HLSL.load(path, env=...).learn(reset_num_timesteps=False).", file=sys.stderr)
            raise
        finally:
            torch.set_num_threads(caller_threads)
        callback.on_training_end()
        return self

    # ------------------------------------------------------------------ safe points
    def _snapshot(self) -> None:
        """Keep the last safe point in memory: an interrupt or a divergence rolls back to it."""
        self._safe_state = {
            "policy": copy.deepcopy(self.policy.state_dict()),
            "trainer": copy.deepcopy(self.trainer.state_dict()),
        }

    def _restore_snapshot_and_save(self, name: str) -> str | None:
        state = getattr(self, "_safe_state", None)
        if state is not None:
            self.policy.load_state_dict(state["policy"])
            self.trainer.load_state_dict(state["trainer"])
        folder = self.checkpoint_dir or (os.getcwd() if name == "interrupted" else None)
        if folder is None:
            return None
        path = os.path.join(folder, f"{name}.zip" if self.checkpoint_dir else f"hlsl_{name}.zip")
        self.save(path)
        return path

    def on_safe_point(self, record: IterationRecord) -> None:
        """An iteration ended (a safe point): checkpoint a finished phase, then keep the state to roll back to."""
        if record.phase_done:
            self._checkpoint_phase(record)
        self._snapshot()

    def on_gradient_update(self) -> None:
        """One VAE gradient step was taken (SB3's ``n_updates`` counter)."""
        self._n_updates += 1

    @property
    def n_updates(self) -> int:
        """VAE gradient steps taken by this model's ``learn`` calls."""
        return self._n_updates

    def _checkpoint_phase(self, record: IterationRecord) -> None:
        if self.checkpoint_dir is None:
            return
        name = f"phase_{record.phase_index:02d}_level{record.phase.level}.zip"
        self.save(os.path.join(self.checkpoint_dir, name))
        self.save(os.path.join(self.checkpoint_dir, "latest.zip"))

    # ------------------------------------------------------------------ logging
    def _log_hparams(self) -> None:
        values: dict[str, Any] = {**self.hierarchy_kwargs, **self.settings_kwargs, "n_phases": len(self.schedule)}
        for config in self.extensions_config:
            values.update({f"{config['name']}.{k}": v for k, v in config.items() if k != "name"})
        hparams = {k: v if isinstance(v, bool | int | float | str) else str(v) for k, v in values.items()}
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


HLSL.__doc__ = (HLSL.__doc__ or "") + flat_form_doc()


def _registered_id(env: Any) -> str | None:
    """The Gymnasium id of the (first) env of a VecEnv, or None (no env, or one made without gym.make)."""
    if env is None:
        return None
    try:
        spec = env.get_attr("spec")[0]
    except (AttributeError, IndexError):
        return None
    return getattr(spec, "id", None)
