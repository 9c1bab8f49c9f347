"""The schedule engine: runs the phases of HLSL training one compression iteration at a time.

Read :meth:`HLSLTrainer.run_iteration` top to bottom for what one iteration does. Each iteration
is atomic: between two iterations (a "safe point") the whole training state is
:meth:`HLSLTrainer.state_dict`, so a run can stop there and resume exactly.

One iteration of a level-1 phase: train on the pending data, select skills, sample the four
pair sets (argmax + three repulsion label sets) that become the next pending data. One iteration
of a level >= 2 phase: select skills, sample argmax (+ repulsion) trajectories from every start
variant in one batched rollout, filter by length, train (docs/algorithm.md, sections 3 and 4).

:meth:`HLSLTrainer.run` is the one training loop; ``HLSL.learn`` drives it through
:class:`TrainerHooks` (callbacks, logging, budgets, safe-point snapshots).
"""

from __future__ import annotations

import copy
import time
import warnings
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from sb3_hlsl.envs import EnvDescriptor, env_descriptor, make_batch_env
from sb3_hlsl.envs.base import BatchEnv
from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.filtering import percentile_filter, ratio_rule
from sb3_hlsl.sampling.level_sets import FROM_RESET, SetLayout, StartVariant, sample_level_sets
from sb3_hlsl.sampling.primitive import (
    PRIMITIVE_SETS,
    apply_repulsion_labels,
    bootstrap_pairs,
    nonbootstrap_pairs,
    random_action_pairs,
)
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import behaviour_novelty, latent_grid, residual_resample, selection_log_weights
from sb3_hlsl.training.beta import BetaMode, as_beta_mode
from sb3_hlsl.training.diagnostics import SkillMetrics, grid_posteriors, metrics_from_batch, skill_metrics
from sb3_hlsl.training.loss import kl_standard_normal
from sb3_hlsl.training.schedule import Phase
from sb3_hlsl.training.settings import TrainSettings
from sb3_hlsl.training.vae import TrainStats, make_optimizer, train_vae

#: reset seed of the composition guard's env copies (the same starts for every measurement)
_GUARD_SEED = 12345


@dataclass
class IterationRecord:
    """What one iteration did: handed to :meth:`TrainerHooks.on_iteration_end` for logging."""

    phase_index: int
    phase: Phase
    iteration: int
    n_selected: int
    beta_mode: BetaMode
    epochs: int
    train: TrainStats
    kept: dict[str, float]
    metrics: SkillMetrics
    grid_mu: np.ndarray
    grid_logvar: np.ndarray
    grid_lengths: np.ndarray
    env_steps: int
    gradient_steps: int
    sampling_seconds: float
    training_seconds: float
    phase_done: bool
    schedule_done: bool
    #: the composition guard's level-2 success after this iteration (None: the guard did not measure)
    guard_success: float | None = None
    #: the guard undid this iteration (its primitives broke level 2; see ``TrainSettings.composition_guard``)
    rolled_back: bool = False

    def scalars(self) -> dict[str, float]:
        out = {
            "n_selected": float(self.n_selected),
            "epochs": float(self.epochs),
            "sampling_seconds": self.sampling_seconds,
            "training_seconds": self.training_seconds,
            **{f"train_{k}": v for k, v in self.train.as_dict().items()},
            **{f"kept_{k}": v for k, v in self.kept.items()},
            **{f"metrics_{k}": float(v) for k, v in self.metrics.to_dict().items() if k != "level"},
        }
        return out


class TrainerHooks:
    """What the engine tells the outside world, and how the outside world stops it (``HLSL`` implements these)."""

    def on_iteration_start(self) -> None:
        """Called before every iteration :meth:`HLSLTrainer.run` starts."""

    def on_env_steps(self, total_env_steps: int) -> None:
        """Called after every sampling call with the running total of primitive env steps."""

    def on_gradient_step(self, level: int, scalars: dict[str, float]) -> None:
        """Called after every VAE gradient step with per-sample loss terms, beta and grad norm."""

    def on_iteration_end(self, record: IterationRecord) -> None:
        """Called at every safe point (the end of an iteration)."""

    def stop_requested(self) -> bool:
        """Checked at every safe point, before each iteration: True ends :meth:`HLSLTrainer.run` there."""
        return False


@dataclass
class _PhaseState:
    """State that lives across the iterations of one phase."""

    optimizer: torch.optim.Optimizer
    old_model: SkillHierarchy | None = None
    pending: TrajectoryBatch | None = None  # level 1: the data of the next training call
    pending_epochs: int = 0
    beta_mode: BetaMode = "logistic"
    guard_reference: float | None = None  # level-2 success of the phase-start model (composition guard)


class HLSLTrainer:
    """Runs a schedule of phases on a :class:`SkillHierarchy`.

    :param hierarchy: the model (trained in place).
    :param env: a Gymnasium env (or id) to copy: the batched samplers are built from it.
    :param schedule: the phases, already validated.
    :param settings: the algorithm hyper-parameters.
    :param seed: seeds the run's generators ONCE (fix i: the reference re-seeded every phase).
    """

    def __init__(
        self,
        hierarchy: SkillHierarchy,
        env: gym.Env | str | None,
        schedule: list[Phase],
        settings: TrainSettings | None = None,
        seed: int | None = None,
    ) -> None:
        self.hierarchy = hierarchy
        self.env_template = env
        self.schedule = list(schedule)
        self.settings = settings or TrainSettings()
        seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1) if seed is None else int(seed)
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator().manual_seed(seed)
        self.grid = torch.from_numpy(latent_grid(self.settings.grid_points_per_dim, hierarchy.latent_dim))
        self.phase_index = 0
        self.iteration = 0
        self.env_steps = 0
        self.gradient_steps = 0
        self._phase: _PhaseState | None = None
        self._cycle_model: SkillHierarchy | None = None
        self._cycle_of_model: int | None = None
        self._reset_batch: TrajectoryBatch | None = None  # from-reset grid rollouts of the current model
        self._envs: dict[int, BatchEnv] = {}
        self._descriptor: EnvDescriptor | None = None
        self._guard_env: BatchEnv | None = None
        if self.settings.diversity_weight > 0 and env is not None:
            self._diversity_descriptor()  # fail now, not after the first level's training

    # ------------------------------------------------------------------ public
    @property
    def done(self) -> bool:
        return self.phase_index >= len(self.schedule)

    @property
    def n_selected(self) -> int:
        return self.settings.n_selected or len(self.grid)

    @property
    def iterations_total(self) -> int:
        """Iterations of the whole schedule."""
        return sum(p.iterations for p in self.schedule)

    @property
    def iterations_done(self) -> int:
        """Iterations of the schedule completed so far."""
        return sum(p.iterations for p in self.schedule[: self.phase_index]) + self.iteration

    def set_env(self, env: gym.Env | str | None) -> None:
        """Sample from copies of ``env`` from now on (the cached env batches of the old one are closed)."""
        for batch_env in self._envs.values():
            batch_env.close()
        self._envs.clear()
        if self._guard_env is not None:
            self._guard_env.close()
        self._guard_env = None
        self._descriptor = None
        self.env_template = env

    def restart(self) -> None:
        """Go back to the first phase (the weights stay as they are) and zero the step counters."""
        self.phase_index = 0
        self.iteration = 0
        self.env_steps = 0
        self.gradient_steps = 0
        self._phase = None
        self._cycle_model = None
        self._cycle_of_model = None
        self._reset_batch = None

    def run(self, hooks: TrainerHooks | None = None) -> bool:
        """The training loop: run iterations until the schedule ends or ``hooks.stop_requested()``.

        Stops only at safe points (between iterations). Returns True when the whole schedule has run.
        """
        hooks = hooks or TrainerHooks()
        while not self.done and not hooks.stop_requested():
            hooks.on_iteration_start()
            self.run_iteration(hooks)
        return self.done

    def run_iteration(self, hooks: TrainerHooks | None = None) -> IterationRecord:
        """Run the next compression iteration of the schedule."""
        if self.done:
            raise RuntimeError("the schedule has already run to its end")
        hooks = hooks or TrainerHooks()
        phase = self.schedule[self.phase_index]
        if self.iteration == 0:
            self._start_phase(phase)
        if phase.level == 1:
            record = self._primitive_iteration(phase, hooks)
        else:
            record = self._level_iteration(phase, hooks)
        self.iteration += 1
        if self.iteration >= phase.iterations:
            self.phase_index += 1
            self.iteration = 0
            self._phase = None
        record.phase_done = self.iteration == 0
        record.schedule_done = self.done
        hooks.on_iteration_end(record)
        return record

    # ------------------------------------------------------------------ phases
    def _start_phase(self, phase: Phase) -> None:
        """New optimiser for the phase; frozen copies of the model for warm-ups and bootstrapping."""
        if phase.cycle != self._cycle_of_model:
            # First phase of a cycle: remember the model as it was when the cycle began.
            self._cycle_model = self._frozen_copy() if phase.cycle >= 0 else None
            self._cycle_of_model = phase.cycle
        old = self._cycle_model if phase.old_model == "cycle_start" else self._frozen_copy()
        self._phase = _PhaseState(
            optimizer=make_optimizer(self.hierarchy, phase.level, self.settings.learning_rate),
            old_model=old,
        )
        self._reset_batch = None
        if self._guards(phase):
            self._phase.guard_reference = self._guard_success()

    def _frozen_copy(self) -> SkillHierarchy:
        old = copy.deepcopy(self.hierarchy)
        old.eval()
        for p in old.parameters():
            p.requires_grad_(False)
        return old

    def _primitive_iteration(self, phase: Phase, hooks: TrainerHooks) -> IterationRecord:
        state = self._phase
        assert state is not None
        guard = self._guards(phase)
        snapshot = self._primitive_snapshot(state) if guard else None
        record = self._primitive_work(phase, hooks)
        if guard:
            assert snapshot is not None and state.guard_reference is not None
            record.guard_success = self._guard_success(hooks)
            if record.guard_success < self.settings.composition_guard * state.guard_reference:
                self._restore_primitive(state, snapshot)
                record.rolled_back = True
                warnings.warn(
                    f"phase {self.phase_index} (level 1), iteration {self.iteration}: the retrained primitives "
                    f"dropped level 2's success from {state.guard_reference:.0%} to {record.guard_success:.0%}; "
                    "the iteration was undone (TrainSettings.composition_guard)",
                    stacklevel=2,
                )
        return record

    def _primitive_work(self, phase: Phase, hooks: TrainerHooks) -> IterationRecord:
        state = self._phase
        assert state is not None
        s = self.settings
        c = self.iteration
        t0 = time.perf_counter()
        # 1. The data to train on: at the first iteration random-action or bootstrapped pairs.
        if c == 0:
            if phase.bootstrap is None:
                data, steps = random_action_pairs(
                    self._env, s.primitive_random_sequences, self.hierarchy.config.primitive_pairs,
                    self.hierarchy.n_actions, self.rng,
                )
                state.pending_epochs = phase.initial_epochs
            else:
                data, steps, _ = self._primitive_sets(phase, self.grid, n_sets=1)
                state.pending_epochs = s.bootstrap_initial_epochs
            self._count_env_steps(steps, hooks)
            state.pending = data
            state.beta_mode = "const" if phase.beta_const else "logistic"
        assert state.pending is not None
        data, epochs, beta_mode = state.pending, state.pending_epochs, state.beta_mode
        t_sample = time.perf_counter() - t0
        # 2. Train the primitive VAE.
        t1 = time.perf_counter()
        stats = self._train(1, data, epochs, beta_mode, hooks)
        t_train = time.perf_counter() - t1
        # 3. Select skills and sample the next data (skipped after the last training call: fix g).
        t2 = time.perf_counter()
        annealed = c < phase.annealed_iterations
        last = c == phase.iterations - 1
        n_selected = 0
        if not (last and s.skip_discarded_sampling):
            skills = self._select_primitive(phase, hooks)
            n_selected = len(skills)
            n_sets = 4 if (annealed or not s.skip_discarded_sampling) else 1
            sets, steps, n_edges = self._primitive_sets(phase, skills, n_sets)
            self._count_env_steps(steps, hooks)
            if n_sets > 1:
                apply_repulsion_labels(
                    sets, self.hierarchy.n_actions, self.rng, n_edges,
                    edge_cap=10 if s.fix_cap_edge_flips else None,
                )
            if annealed:
                state.pending, state.pending_epochs = sets, s.logistic_epochs_primitive
            else:
                argmax_set = PRIMITIVE_SETS.index("argmax")
                state.pending = sets.select(torch.nonzero(sets.source == argmax_set).squeeze(1))
                state.pending_epochs, state.beta_mode = phase.const_epochs, "const"
        metrics, mu, logvar, lengths = self._grid_diagnostics(1, hooks)
        t_sample += time.perf_counter() - t2
        return self._record(
            phase, n_selected, beta_mode, epochs, stats, {"pairs": float(len(data))},
            metrics, mu, logvar, lengths, t_sample, t_train,
        )

    def _level_iteration(self, phase: Phase, hooks: TrainerHooks) -> IterationRecord:
        s = self.settings
        c = self.iteration
        level, boot = phase.level, phase.bootstrap
        horizon = self.hierarchy.horizon(level)
        annealed = 0 < c < phase.annealed_iterations
        t0 = time.perf_counter()
        # 1. Skills: the whole grid with random sub-skills at first, else selected by KL and length.
        if c == 0 and boot is None:
            skills, base_prob, variants = self.grid, 1.0, [self._own_start(level)]
        else:
            skills, base_prob = self._select_level(phase, hooks), 0.0
            variants = [FROM_RESET if boot is not None else self._own_start(level)]
            if boot is not None:
                variants += [StartVariant(level, None)] + [StartVariant(boot, n) for n in s.warmup_top_steps]
        # 2. Sample every set in one batched rollout; repulsion sets only where they are used.
        n_rep = 3 if c > 0 and (annealed or not s.skip_discarded_sampling) else 0
        batch, steps = sample_level_sets(
            self.hierarchy, level, skills, variants, n_rep, self._env, self.rng, self.generator,
            old=self._warm_up_model(boot), grid=self.grid,
            replace_prob=base_prob, repulsion_replace_prob=s.repulsion_prob,
            code_pool_size=self._code_pool(len(skills)),
        )
        self._count_env_steps(steps, hooks)
        # 3. Keep the long trajectories (argmax/repulsion ratio rule when annealing).
        data, kept = self._filter_level(batch, SetLayout(len(variants), n_rep), annealed and n_rep > 0, horizon)
        t_sample = time.perf_counter() - t0
        # 4. Train the level's VAE.
        epochs = phase.initial_epochs if c == 0 else (s.logistic_epochs_level if annealed else phase.const_epochs)
        beta_mode: BetaMode = "logistic" if (c == 0 or annealed) else "const"
        if phase.consolidate:
            beta_mode = "const"
        t1 = time.perf_counter()
        stats = self._train(level, data, epochs, beta_mode, hooks)
        t_train = time.perf_counter() - t1
        t2 = time.perf_counter()
        metrics, mu, logvar, lengths = self._grid_diagnostics(level, hooks)
        t_sample += time.perf_counter() - t2
        return self._record(
            phase, len(skills), beta_mode, epochs, stats, kept, metrics, mu, logvar, lengths, t_sample, t_train
        )

    # ------------------------------------------------------------------ composition guard
    def _guards(self, phase: Phase) -> bool:
        """The guard watches the primitive retrainings, once level 2 exists (docs/deviations.md, section 5)."""
        return self.settings.composition_guard > 0 and phase.level == 1 and phase.bootstrap is not None

    def _guard_success(self, hooks: TrainerHooks | None = None) -> float:
        """Level-2 success of the current model: the grid's argmax rollouts from fixed reset states.

        Its own env copies and generator, reset to the same seed every time, so the guard measures
        every model on the same starts and draws nothing from the run's random streams: a run in
        which the guard never undoes an iteration trains exactly as without it.
        """
        if self._guard_env is None:
            self._guard_env = make_batch_env(self._template(), len(self.grid), time_limit=False)
        self._guard_env.seed(_GUARD_SEED)
        generator = torch.Generator().manual_seed(_GUARD_SEED)
        batch, _ = rollout(self.hierarchy, 2, self.grid, self._guard_env, generator=generator)
        if hooks is not None:
            self._count_env_steps(batch.n_steps, hooks)
        return metrics_from_batch(batch, 2, self.hierarchy.horizon(2), None).success_rate

    def _primitive_snapshot(self, state: _PhaseState) -> dict[str, Any]:
        """What an undone level-1 iteration restores: the weights, the optimiser and the pending data."""
        return {
            "weights": {k: v.detach().clone() for k, v in self.hierarchy.level_module(1).state_dict().items()},
            "optimizer": copy.deepcopy(state.optimizer.state_dict()),
            "pending": state.pending,
            "pending_epochs": state.pending_epochs,
            "beta_mode": state.beta_mode,
        }

    def _restore_primitive(self, state: _PhaseState, snapshot: dict[str, Any]) -> None:
        """Undo a level-1 iteration: the next one trains again on the same data (new shuffles and draws)."""
        self.hierarchy.level_module(1).load_state_dict(snapshot["weights"])
        state.optimizer.load_state_dict(snapshot["optimizer"])
        state.pending, state.pending_epochs, state.beta_mode = (
            snapshot["pending"], snapshot["pending_epochs"], snapshot["beta_mode"]
        )

    # ------------------------------------------------------------------ pieces
    def _template(self) -> gym.Env | str:
        if self.env_template is None:
            raise ValueError("the trainer has no env to sample from: give the model an env (set_env)")
        return self.env_template

    def _env(self, n: int) -> BatchEnv:
        """A batch of ``n`` env copies, re-seeded from the run's generator (so runs are reproducible)."""
        env = self._envs.get(n)
        if env is None:
            env = make_batch_env(self._template(), n, time_limit=False)
            self._envs[n] = env
        env.seed(int(self.rng.integers(2**31)))
        return env

    def _count_env_steps(self, steps: int, hooks: TrainerHooks) -> None:
        self.env_steps += int(steps)
        hooks.on_env_steps(self.env_steps)

    def _own_start(self, level: int) -> StartVariant:
        """Start variant of an unbootstrapped level phase: reset, or partly where the level's own skills end."""
        share = self.settings.warm_start_share
        return FROM_RESET if share == 0.0 else StartVariant(level, None, share=share)

    def _warm_up_model(self, bootstrap: int | None) -> SkillHierarchy | None:
        """Who runs the warm-ups: the frozen old model when bootstrapping; else the model being trained.

        An unbootstrapped phase warms up only with its own level (``warm_start_share``): its skills as
        they are now, so that the warm states are where today's skills hand over, even in the
        level's first phase, whose phase-start copy is untrained.
        """
        if self._phase is None:
            return None
        return self._phase.old_model if bootstrap is not None else self.hierarchy

    def _code_pool(self, n_selected: int) -> int | None:
        """Grid codes for warm-ups: the full grid (fix d) or, as the reference, its first |S| points."""
        return None if self.settings.fix_full_grid_draws else n_selected

    def _primitive_sets(
        self, phase: Phase, skills: Tensor, n_sets: int
    ) -> tuple[TrajectoryBatch, int, np.ndarray | None]:
        s = self.settings
        if phase.bootstrap is None:
            batch, steps = nonbootstrap_pairs(
                self.hierarchy, skills, skills, n_sets, self._env, self.rng, s.primitive_rounds, s.primitive_block
            )
            return batch, steps, None
        assert self._phase is not None and self._phase.old_model is not None
        return bootstrap_pairs(
            self.hierarchy, self._phase.old_model, skills, n_sets, phase.bootstrap, self.grid, self._env,
            self.rng, self.generator, buffer_len=s.bootstrap_buffer, level2_share=s.bootstrap_level2_share,
            random_split=s.fix_random_bootstrap_split, code_pool_size=self._code_pool(len(skills)),
        )

    def _resample(self, log_weights: np.ndarray) -> Tensor:
        idx = residual_resample(
            log_weights, self.n_selected, self.rng, drop_trailing=not self.settings.fix_full_grid_draws
        )
        return self.grid[torch.from_numpy(idx)]

    def _select_primitive(self, phase: Phase, hooks: TrainerHooks) -> Tensor:
        """Score every grid skill by exp(KL) of its own pairs (sampled as the phase samples) and resample."""
        scored, steps, _ = self._primitive_sets(phase, self.grid, n_sets=1)
        self._count_env_steps(steps, hooks)
        with torch.no_grad():
            mu, logvar = self.hierarchy.encode(1, scored.observations, actions=scored.actions)
        return self._resample(selection_log_weights(kl_standard_normal(mu, logvar).double().numpy()))

    def _select_level(self, phase: Phase, hooks: TrainerHooks) -> Tensor:
        """Score every grid skill by exp(KL) x max(T - floor, 0)^2 of one argmax rollout and resample."""
        level = phase.level
        if phase.bootstrap is None and self._reset_batch is not None and self.settings.skip_discarded_sampling:
            batch = self._reset_batch  # the diagnostics rollouts of this very model (fix g)
        else:
            variant = FROM_RESET if phase.bootstrap is None else StartVariant(
                phase.bootstrap, self.settings.selection_warmup_top_steps
            )
            assert self._phase is not None
            batch, steps = sample_level_sets(
                self.hierarchy, level, self.grid, [variant], 0, self._env, self.rng, self.generator,
                old=self._phase.old_model, grid=self.grid, code_pool_size=self._code_pool(self.n_selected),
            )
            self._count_env_steps(steps, hooks)
        with torch.no_grad():
            mu, logvar = self.hierarchy.encode(level, batch.observations, lengths=batch.lengths)
        kl = kl_standard_normal(mu, logvar).double().numpy()
        cap = self.settings.length_floor_ratio * self.hierarchy.horizon(level)
        log_weights = selection_log_weights(kl, batch.lengths.numpy(), cap)
        if self.settings.diversity_weight > 0:
            log_weights = log_weights + self.settings.diversity_weight * self._novelty(batch, log_weights)
        return self._resample(log_weights)

    def _diversity_descriptor(self) -> EnvDescriptor:
        """The env's descriptor, for the behaviour features (a one-copy probe, built once per env)."""
        if self._descriptor is None:
            probe = make_batch_env(self._template(), 1, time_limit=False)
            try:
                self._descriptor = env_descriptor(probe)
            finally:
                probe.close()
        descriptor = self._descriptor
        if descriptor.position_dim is None:
            raise ValueError(
                "diversity_weight needs an env that declares where its position lives (hlsl_descriptor."
                "position_dim, as CartPole-mod does); this env declares none: set diversity_weight=0"
            )
        return descriptor

    def _novelty(self, batch: TrajectoryBatch, log_weights: np.ndarray) -> np.ndarray:
        """Behaviour rarity of each scored skill (0 where it has no weight anyway); see ``diversity_weight``.

        Behaviour = the travel over the first ``w`` steps and the speed at step ``w``, where ``w`` is
        the shortest rollout among the candidates (the skills with weight): every candidate is
        described over the same span, so a skill that falls (and ends with an odd speed) does not
        look rare for falling. Read from the recorded observations, not the env's final states,
        which a resumed run does not keep.
        """
        descriptor = self._diversity_descriptor()
        candidates = np.isfinite(log_weights)
        novelty = np.zeros(len(batch))
        if candidates.sum() < 2:
            return novelty
        window = int(batch.lengths[torch.from_numpy(candidates)].min())
        obs = batch.observations.double()  # (N, T, obs_dim)
        features = [obs[:, window - 1, descriptor.position_dim] - obs[:, 0, descriptor.position_dim]]
        if descriptor.velocity_dim is not None:
            features.append(obs[:, window - 1, descriptor.velocity_dim])
        novelty[candidates] = behaviour_novelty(torch.stack(features, dim=1).numpy()[candidates])
        return novelty

    def _filter_level(
        self, batch: TrajectoryBatch, layout: SetLayout, ratio: bool, horizon: int
    ) -> tuple[TrajectoryBatch, dict[str, float]]:
        """Per start variant keep the long trajectories; the from-reset cutoff caps the others."""
        s = self.settings
        lengths = batch.lengths.numpy()
        source = batch.source.numpy()
        keep: list[np.ndarray] = []
        cap: float | None = None
        n_argmax = n_rep_kept = 0
        for k in range(layout.n_variants):
            a_idx, r_idx = layout.argmax_rows(source, k), layout.repulsion_rows(source, k)
            pct = s.argmax_percentile if k == 0 else s.warm_percentile
            if ratio:
                res = ratio_rule(lengths[a_idx], lengths[r_idx], pct, horizon, cap=cap)
            else:
                res = percentile_filter(lengths[a_idx], pct, cap=cap)
            if k == 0:
                cap = res.cutoff
            keep += [a_idx[res.argmax_keep], r_idx[res.repulsion_keep]]
            n_argmax += len(res.argmax_keep)
            n_rep_kept += len(res.repulsion_keep)
        index = np.concatenate(keep)
        data = batch.select(index)
        argmax_rows = layout.is_argmax(source)
        kept = {
            "argmax": float(n_argmax),
            "repulsion": float(n_rep_kept),
            "cutoff": float(cap if cap is not None else 0.0),
            "argmax_median_length": float(np.median(lengths[argmax_rows])),
            "kept_mean_length": float(lengths[index].mean()) if len(index) else 0.0,
        }
        return data, kept

    def _train(
        self, level: int, data: TrajectoryBatch, epochs: int, beta_mode: BetaMode, hooks: TrainerHooks
    ) -> TrainStats:
        assert self._phase is not None
        s = self.settings

        def on_step(scalars: dict[str, float]) -> None:
            self.gradient_steps += 1
            hooks.on_gradient_step(level, scalars)

        return train_vae(
            self.hierarchy, level, data, epochs, beta_mode, self._phase.optimizer, self.generator,
            batch_size=s.batch_size, clip_value=s.grad_clip_value, clip_norm=s.grad_clip_norm,
            mask_padding=s.fix_mask_padding, free_bits=self._free_bits(level),
            beta_target=s.beta_target if level >= 2 else 1.0, on_step=on_step,
        )

    def _free_bits(self, level: int) -> float:
        """The KL floor of ``level``'s ELBO: ``free_bits`` up to ``free_bits_top_level``, none above."""
        top = self.settings.free_bits_top_level
        return self.settings.free_bits if top is None or level <= top else 0.0

    def _grid_diagnostics(
        self, level: int, hooks: TrainerHooks
    ) -> tuple[SkillMetrics, np.ndarray, np.ndarray, np.ndarray]:
        """Skill metrics and grid posteriors of the current model, from argmax grid rollouts from reset."""
        env = self._env(len(self.grid))
        batch, _ = rollout(self.hierarchy, level, self.grid, env, generator=self.generator)
        self._count_env_steps(batch.n_steps, hooks)
        self._reset_batch = batch if level > 1 else None
        # Travel is the change of the env's declared position (x on CartPole-mod); envs that declare
        # none, or cannot report their final state, get no travel statistics.
        metrics = skill_metrics(self.hierarchy, level, env, self.grid, rollout_batch=batch)
        mu, logvar = grid_posteriors(self.hierarchy, level, batch)
        return metrics, mu.numpy(), logvar.numpy(), batch.lengths.numpy()

    def _record(
        self, phase: Phase, n_selected: int, beta_mode: BetaMode, epochs: int, stats: TrainStats,
        kept: dict[str, float],
        metrics: SkillMetrics, mu: np.ndarray, logvar: np.ndarray, lengths: np.ndarray, t_sample: float, t_train: float,
    ) -> IterationRecord:
        return IterationRecord(
            phase_index=self.phase_index, phase=phase, iteration=self.iteration, n_selected=n_selected,
            beta_mode=beta_mode, epochs=epochs, train=stats, kept=kept, metrics=metrics, grid_mu=mu,
            grid_logvar=logvar, grid_lengths=lengths, env_steps=self.env_steps, gradient_steps=self.gradient_steps,
            sampling_seconds=t_sample, training_seconds=t_train, phase_done=False, schedule_done=False,
        )

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume at this safe point, except the hierarchy's own weights.

        Only tensors and plain Python values, so it loads with ``torch.load(weights_only=True)``.
        """
        phase = self._phase
        out: dict[str, Any] = {
            "phase_index": self.phase_index,
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "gradient_steps": self.gradient_steps,
            "numpy_rng": _rng_to_tensors(self.rng),
            "torch_rng": self.generator.get_state(),
            "cycle_of_model": -2 if self._cycle_of_model is None else self._cycle_of_model,
            "cycle_model": None if self._cycle_model is None else self._cycle_model.state_dict(),
            "phase": None,
            "reset_batch": None if self._reset_batch is None else self._reset_batch.to_dict(),
        }
        if phase is not None:
            out["phase"] = {
                "optimizer": phase.optimizer.state_dict(),
                "old_model": None if phase.old_model is None else phase.old_model.state_dict(),
                "old_is_cycle_model": phase.old_model is not None and phase.old_model is self._cycle_model,
                "pending": None if phase.pending is None else phase.pending.to_dict(),
                "pending_epochs": phase.pending_epochs,
                "beta_mode": phase.beta_mode,
                "guard_reference": phase.guard_reference,
            }
        return out

    def load_state_dict(self, state: dict[str, Any], strict: bool = True) -> None:
        """Restore a :meth:`state_dict` (the hierarchy's weights must already be loaded)."""
        del strict  # every key is required; a missing one raises KeyError naming it
        self.phase_index = int(state["phase_index"])
        self.iteration = int(state["iteration"])
        self.env_steps = int(state["env_steps"])
        self.gradient_steps = int(state["gradient_steps"])
        _rng_from_tensors(self.rng, state["numpy_rng"])
        self.generator.set_state(state["torch_rng"])
        cycle = int(state["cycle_of_model"])
        self._cycle_of_model = None if cycle == -2 else cycle
        self._cycle_model = None
        if state["cycle_model"] is not None:
            self._cycle_model = self._frozen_copy()
            self._cycle_model.load_state_dict(state["cycle_model"])
        self._phase = None
        saved_batch = state.get("reset_batch")
        self._reset_batch = None if saved_batch is None else TrajectoryBatch.from_dict(saved_batch)
        saved = state["phase"]
        if saved is not None and not self.done:
            phase = self.schedule[self.phase_index]
            old = None
            if saved["old_model"] is not None:
                if saved["old_is_cycle_model"]:
                    old = self._cycle_model
                else:
                    old = self._frozen_copy()
                    old.load_state_dict(saved["old_model"])
            optimizer = make_optimizer(self.hierarchy, phase.level, self.settings.learning_rate)
            optimizer.load_state_dict(saved["optimizer"])
            self._phase = _PhaseState(
                optimizer=optimizer,
                old_model=old,
                pending=None if saved["pending"] is None else TrajectoryBatch.from_dict(saved["pending"]),
                pending_epochs=int(saved["pending_epochs"]),
                beta_mode=as_beta_mode(saved["beta_mode"]),
                guard_reference=saved.get("guard_reference"),  # absent in checkpoints from before the guard
            )


def _rng_to_tensors(rng: np.random.Generator) -> dict[str, Any]:
    state = rng.bit_generator.state
    if state["bit_generator"] != "PCG64":
        raise ValueError("only PCG64 generators can be saved")
    inner = state["state"]
    return {
        "state": str(inner["state"]),
        "inc": str(inner["inc"]),
        "has_uint32": int(state["has_uint32"]),
        "uinteger": int(state["uinteger"]),
    }


def _rng_from_tensors(rng: np.random.Generator, saved: dict[str, Any]) -> None:
    rng.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": int(saved["state"]), "inc": int(saved["inc"])},
        "has_uint32": int(saved["has_uint32"]),
        "uinteger": int(saved["uinteger"]),
    }
