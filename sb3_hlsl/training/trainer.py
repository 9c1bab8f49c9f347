"""The schedule engine: runs the phases of HLSL training one compression iteration at a time.

Read :meth:`HLSLTrainer.run_iteration` top to bottom for what one iteration does: the phase's
step (select -> sample -> filter -> train), then the extensions that guard the phase accept it or
the trainer undoes it. Each iteration is atomic: between two iterations (a "safe point") the whole
training state is :meth:`HLSLTrainer.state_dict`, so a run can stop there and resume exactly.

One iteration of a level-1 phase: train on the pending data, select skills, sample the four
pair sets (argmax + three repulsion label sets) that become the next pending data. One iteration
of a level >= 2 phase: select skills, sample argmax (+ repulsion) trajectories from every start
variant in one batched rollout, filter by length, train (docs/algorithm.md, sections 3 and 4).

Options beyond the paper are :class:`~sb3_hlsl.extensions.Extension` objects that plug in at
declared points (start states, selection weights, loss shaping, accept or undo); the engine has
no branch for any one of them. :meth:`HLSLTrainer.run` is the one training loop; ``HLSL.learn``
drives it through :class:`TrainerHooks` (callbacks, logging, budgets, safe-point snapshots).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from sb3_hlsl.envs import make_batch_env, probe_batch_env
from sb3_hlsl.envs.base import BatchEnv
from sb3_hlsl.envs.prefix import BatchPrefix
from sb3_hlsl.extensions.base import Extension, extensions_from_config
from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.sampling.context import SamplingContext
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.filtering import filter_level_sets
from sb3_hlsl.sampling.level_sets import FROM_RESET, SetLayout, StartVariant, sample_level_sets
from sb3_hlsl.sampling.primitive import (
    PRIMITIVE_SETS,
    apply_repulsion_labels,
    bootstrap_pairs,
    nonbootstrap_pairs,
    random_action_pairs,
)
from sb3_hlsl.sampling.rollout import has_state_access, rollout
from sb3_hlsl.sampling.selection import latent_grid, residual_resample, selection_log_weights
from sb3_hlsl.training.beta import BetaMode, as_beta_mode
from sb3_hlsl.training.diagnostics import grid_posteriors, skill_metrics
from sb3_hlsl.training.loss import LossShaping, kl_standard_normal
from sb3_hlsl.training.records import IterationRecord, TrainerHooks
from sb3_hlsl.training.schedule import Phase
from sb3_hlsl.training.settings import TrainSettings
from sb3_hlsl.training.state import PhaseState, UndoPoint, frozen_copy, rng_from_tensors, rng_to_tensors
from sb3_hlsl.training.vae import TrainStats, make_optimizer, train_vae

__all__ = ["HLSLTrainer", "IterationRecord", "TrainerHooks"]


class HLSLTrainer:
    """Runs a schedule of phases on a :class:`SkillHierarchy`.

    :param hierarchy: the model (trained in place).
    :param env: a Gymnasium env (or id) to copy: the batched samplers are built from it.
    :param schedule: the phases, already validated.
    :param settings: the algorithm hyper-parameters.
    :param seed: seeds the run's generators ONCE (fix i: the reference re-seeded every phase).
    :param extensions: options beyond the paper (objects or their config dicts), in the order they apply.
    """

    def __init__(
        self,
        hierarchy: SkillHierarchy,
        env: gym.Env | str | None,
        schedule: list[Phase],
        settings: TrainSettings | None = None,
        seed: int | None = None,
        extensions: Sequence[Extension | dict[str, Any]] = (),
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
        self._phase: PhaseState | None = None
        self._cycle_model: SkillHierarchy | None = None
        self._cycle_of_model: int | None = None
        self._reset_batch: TrajectoryBatch | None = None  # from-reset grid rollouts of the current model
        self._envs: dict[int, BatchEnv] = {}
        self._has_state_access: bool | None = None
        self._hooks = TrainerHooks()
        self.extensions = extensions_from_config(extensions)
        for extension in self.extensions:
            extension.bind(self)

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
        self._has_state_access = None
        for extension in self.extensions:
            extension.on_env_change()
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

    def env_template_or_raise(self) -> gym.Env | str:
        """The env the samplers copy; a clear error when the model has none."""
        if self.env_template is None:
            raise ValueError("the trainer has no env to sample from: give the model an env (set_env)")
        return self.env_template

    def count_env_steps(self, steps: int) -> None:
        """Add primitive env steps to the run's count (every sampler and measurement reports here)."""
        self.env_steps += int(steps)
        self._hooks.on_env_steps(self.env_steps)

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
        self._hooks = hooks or TrainerHooks()
        phase = self.schedule[self.phase_index]
        if self.iteration == 0:
            self._start_phase(phase)
        guards = [e for e in self.extensions if e.guards(self, phase)]
        if guards and phase.level == 1 and self.iteration == 0 and self._phase is not None:
            # the first data exist before the undo point: an undone first iteration retrains on them
            self._phase.first_data_seconds = self._first_primitive_data(phase)
        undo_point = UndoPoint.take(self.hierarchy, phase.level, self._phase, self._reset_batch) if guards else None
        record = self._primitive_step(phase) if phase.level == 1 else self._level_step(phase)
        record.phase_index, record.iteration = self.phase_index, self.iteration
        verdicts = [extension.accept(self, phase, record) for extension in guards]  # every guard measures
        if undo_point is not None and not all(verdicts):
            # the next iteration trains again on the same data (new shuffles and draws)
            self._reset_batch = undo_point.restore(self.hierarchy, self._phase)
            record.undone = True
        for extension in self.extensions:
            extension.on_iteration_end(self, phase, record)
        self.iteration += 1
        if self.iteration >= phase.iterations:
            restarts = [extension.restart_phase(self, phase, record) for extension in self.extensions]
            record.restarted = any(restarts)  # the same phase again, from its first iteration
            self.phase_index += 0 if record.restarted else 1
            self.iteration = 0
            self._phase = None
            # Only a phase in progress reads it (each phase starts by dropping it): kept past the
            # phase's end it is 6 MB of dead data in every phase checkpoint and the final model.
            self._reset_batch = None
        record.env_steps, record.gradient_steps = self.env_steps, self.gradient_steps
        record.phase_done = self.iteration == 0
        record.schedule_done = self.done
        self._hooks.on_iteration_end(record)
        return record

    # ------------------------------------------------------------------ phases
    def _start_phase(self, phase: Phase) -> None:
        """New optimiser for the phase; frozen copies of the model for warm-ups and bootstrapping."""
        if phase.cycle != self._cycle_of_model:
            # First phase of a cycle: remember the model as it was when the cycle began.
            self._cycle_model = frozen_copy(self.hierarchy) if phase.cycle >= 0 else None
            self._cycle_of_model = phase.cycle
        old = self._cycle_model if phase.old_model == "cycle_start" else frozen_copy(self.hierarchy)
        self._phase = PhaseState(
            optimizer=make_optimizer(self.hierarchy, phase.level, self.settings.learning_rate),
            old_model=old,
        )
        self._reset_batch = None
        for extension in self.extensions:
            extension.on_phase_start(self, phase)

    def _first_primitive_data(self, phase: Phase) -> float:
        """A primitive phase's first data, as the phase's pending data: random-action or bootstrapped pairs.

        Returns the seconds it took (counted as the first iteration's sampling time).
        """
        state, s = self._phase, self.settings
        assert state is not None
        t0 = time.perf_counter()
        if phase.bootstrap is None:
            data, steps = random_action_pairs(
                self._context(), s.primitive_random_sequences, self.hierarchy.config.primitive_pairs,
                held=s.resolved_random_actions(self.hierarchy.continuous) == "held",
            )
            state.pending_epochs = phase.initial_epochs
        else:
            data, steps, _ = self._primitive_sets(phase, self.grid, n_sets=1)
            state.pending_epochs = s.bootstrap_initial_epochs
        self.count_env_steps(steps)
        state.pending = data
        state.beta_mode = "const" if phase.beta_const else "logistic"
        return time.perf_counter() - t0

    def _primitive_step(self, phase: Phase) -> IterationRecord:
        """Level 1: train on the pending data, then select skills and sample the next pending data."""
        state = self._phase
        assert state is not None
        s = self.settings
        c = self.iteration
        t0 = time.perf_counter()
        # 1. The data to train on: at the first iteration random-action or bootstrapped pairs (made
        #    before the undo point when an extension guards, so an undone first iteration keeps them).
        first_data_seconds = 0.0 if c > 0 or state.pending is not None else self._first_primitive_data(phase)
        assert state.pending is not None
        data, epochs, beta_mode = state.pending, state.pending_epochs, state.beta_mode
        t_sample = time.perf_counter() - t0 + state.first_data_seconds + first_data_seconds
        state.first_data_seconds = 0.0
        # 2. Train the primitive VAE.
        t1 = time.perf_counter()
        stats = self._train(1, data, epochs, beta_mode)
        t_train = time.perf_counter() - t1
        # 3. Select skills and sample the next data (skipped after the last training call: fix g).
        t2 = time.perf_counter()
        annealed = c < phase.annealed_iterations
        last = c == phase.iterations - 1
        n_selected = 0
        if not (last and s.skip_discarded_sampling):
            skills = self._select_primitive(phase)
            n_selected = len(skills)
            n_sets = 4 if (annealed or not s.skip_discarded_sampling) else 1
            sets, steps, n_edges = self._primitive_sets(phase, skills, n_sets)
            self.count_env_steps(steps)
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
        diagnostics = self._grid_diagnostics(1)
        t_sample += time.perf_counter() - t2
        return IterationRecord(
            phase_index=self.phase_index, phase=phase, iteration=c, n_selected=n_selected, beta_mode=beta_mode,
            epochs=epochs, train=stats, kept={"pairs": float(len(data))}, **diagnostics,
            sampling_seconds=t_sample, training_seconds=t_train,
        )

    def _level_step(self, phase: Phase) -> IterationRecord:
        """Level >= 2: select skills, sample every start variant's sets, filter by length, train."""
        s = self.settings
        c = self.iteration
        level, boot = phase.level, phase.bootstrap
        annealed = 0 < c < phase.annealed_iterations
        t0 = time.perf_counter()
        # 1. Skills: the whole grid with random sub-skills at first, else selected by KL and length.
        if c == 0 and boot is None:
            skills, base_prob, variants = self.grid, 1.0, [self._own_start(level)]
        else:
            skills, base_prob = self._select_level(phase), 0.0
            variants = [FROM_RESET if boot is not None else self._own_start(level)]
            if boot is not None:
                variants += [StartVariant(level, None)] + [StartVariant(boot, n) for n in s.warmup_top_steps]
        # 2. Sample every set in one batched rollout; repulsion sets only where they are used.
        n_rep = 3 if c > 0 and (annealed or not s.skip_discarded_sampling) else 0
        ctx = self._context(old=self._warm_up_model(boot), code_pool=len(skills))
        batch, steps = sample_level_sets(
            ctx, level, skills, variants, n_rep, replace_prob=base_prob, repulsion_replace_prob=s.repulsion_prob
        )
        self.count_env_steps(steps)
        # 3. Keep the long trajectories (argmax/repulsion ratio rule when annealing).
        data, kept = filter_level_sets(
            batch, SetLayout(len(variants), n_rep), annealed and n_rep > 0, self.hierarchy.horizon(level),
            s.argmax_percentile, s.warm_percentile,
            ties=s.resolved_length_ties(self.hierarchy.continuous), rng=self.rng,
        )
        t_sample = time.perf_counter() - t0
        # 4. Train the level's VAE.
        epochs = phase.initial_epochs if c == 0 else (s.logistic_epochs_level if annealed else phase.const_epochs)
        beta_mode: BetaMode = "logistic" if (c == 0 or annealed) and not phase.consolidate else "const"
        t1 = time.perf_counter()
        stats = self._train(level, data, epochs, beta_mode)
        t_train = time.perf_counter() - t1
        t2 = time.perf_counter()
        diagnostics = self._grid_diagnostics(level)
        t_sample += time.perf_counter() - t2
        return IterationRecord(
            phase_index=self.phase_index, phase=phase, iteration=c, n_selected=len(skills), beta_mode=beta_mode,
            epochs=epochs, train=stats, kept=kept, **diagnostics, sampling_seconds=t_sample, training_seconds=t_train,
        )

    # ------------------------------------------------------------------ pieces
    def _env(self, n: int) -> BatchEnv:
        """A batch of ``n`` env copies, re-seeded from the run's generator (so runs are reproducible)."""
        env = self._envs.get(n)
        if env is None:
            # Envs without state access are envpool's MuJoCo, whose copies are costly in memory: a smaller
            # batch is the first copies of a bigger one (safe there: envs/prefix.py says why).
            bigger = [e for e in self._envs.values() if e.num_envs > n and not isinstance(e, BatchPrefix)]
            if bigger and not self._state_access():
                env = BatchPrefix(min(bigger, key=lambda e: e.num_envs), n)
            else:
                env = make_batch_env(self.env_template_or_raise(), n, time_limit=False)
            self._envs[n] = env
        env.seed(int(self.rng.integers(2**31)))
        return env

    def env_batch(self, n: int) -> BatchEnv:
        """``n`` env copies for an extension's measurement: the samplers' own batches, re-seeded from the run."""
        return self._env(n)

    def _context(self, old: SkillHierarchy | None = None, code_pool: int | None = None) -> SamplingContext:
        """The samplers' shared context; ``code_pool``: the reference's grid-code pool (bug d), if not fixed."""
        return SamplingContext(
            hierarchy=self.hierarchy, env_factory=self._env, rng=self.rng, generator=self.generator,
            grid=self.grid, old=old, code_pool_size=None if self.settings.fix_full_grid_draws else code_pool,
            state_access=self._state_access(),
        )

    def _state_access(self) -> bool:
        """Whether this env's batches can set their state (asked once, of a one-copy batch)."""
        if self._has_state_access is None:
            with probe_batch_env(self.env_template_or_raise()) as probe:
                self._has_state_access = has_state_access(probe)
        return self._has_state_access

    def _own_start(self, level: int) -> StartVariant:
        """Start variant of an unbootstrapped level phase: reset, unless an extension says otherwise."""
        for extension in self.extensions:
            variant = extension.start_variant(self, level)
            if variant is not None:
                return variant
        return FROM_RESET

    def _warm_up_model(self, bootstrap: int | None) -> SkillHierarchy | None:
        """Who runs the warm-ups: the frozen old model when bootstrapping; else the model being trained.

        An unbootstrapped phase warms up only with its own level (extensions' start variants): its
        skills as they are now, so that the warm states are where today's skills hand over, even in
        the level's first phase, whose phase-start copy is untrained.
        """
        if self._phase is None:
            return None
        return self._phase.old_model if bootstrap is not None else self.hierarchy

    def _primitive_sets(
        self, phase: Phase, skills: Tensor, n_sets: int
    ) -> tuple[TrajectoryBatch, int, np.ndarray | None]:
        s = self.settings
        if phase.bootstrap is None:
            batch, steps = nonbootstrap_pairs(
                self._context(), skills, skills, n_sets, s.primitive_rounds, s.primitive_block
            )
            return batch, steps, None
        assert self._phase is not None and self._phase.old_model is not None
        return bootstrap_pairs(
            self._context(old=self._phase.old_model, code_pool=len(skills)), skills, n_sets, phase.bootstrap,
            buffer_len=s.bootstrap_buffer, level2_share=s.bootstrap_level2_share,
            random_split=s.fix_random_bootstrap_split,
        )

    def _resample(self, level: int, batch: TrajectoryBatch, log_weights: np.ndarray) -> Tensor:
        """The selected skills: resampled from the scored grid by weight (after the extensions' changes)."""
        for extension in self.extensions:
            log_weights = extension.selection_log_weights(self, level, batch, log_weights)
        idx = residual_resample(
            log_weights, self.n_selected, self.rng, drop_trailing=not self.settings.fix_full_grid_draws
        )
        return self.grid[torch.from_numpy(idx)]

    def _select_primitive(self, phase: Phase) -> Tensor:
        """Score every grid skill by exp(KL) of its own pairs (sampled as the phase samples) and resample."""
        scored, steps, _ = self._primitive_sets(phase, self.grid, n_sets=1)
        self.count_env_steps(steps)
        with torch.no_grad():
            mu, logvar = self.hierarchy.encode(1, scored.observations, actions=scored.actions)
        return self._resample(1, scored, selection_log_weights(kl_standard_normal(mu, logvar).double().numpy()))

    def _select_level(self, phase: Phase) -> Tensor:
        """Score every grid skill by exp(KL) x max(T - floor, 0)^2 of one argmax rollout and resample."""
        level = phase.level
        if phase.bootstrap is None and self._reset_batch is not None and self.settings.skip_discarded_sampling:
            batch = self._reset_batch  # the diagnostics rollouts of this very model (fix g)
        else:
            variant = FROM_RESET if phase.bootstrap is None else StartVariant(
                phase.bootstrap, self.settings.selection_warmup_top_steps
            )
            assert self._phase is not None
            ctx = self._context(old=self._phase.old_model, code_pool=self.n_selected)
            batch, steps = sample_level_sets(ctx, level, self.grid, [variant], 0)
            self.count_env_steps(steps)
        with torch.no_grad():
            mu, logvar = self.hierarchy.encode(level, batch.observations, lengths=batch.lengths)
        kl = kl_standard_normal(mu, logvar).double().numpy()
        cap = self.settings.length_floor_ratio * self.hierarchy.horizon(level)
        return self._resample(level, batch, selection_log_weights(kl, batch.lengths.numpy(), cap))

    def loss_shaping(self, level: int) -> LossShaping:
        """The ELBO shaping of ``level``: the paper's, changed by the extensions in order."""
        shaping = LossShaping()
        for extension in self.extensions:
            shaping = extension.loss_shaping(level, shaping)
        return shaping

    def _train(self, level: int, data: TrajectoryBatch, epochs: int, beta_mode: BetaMode) -> TrainStats:
        assert self._phase is not None

        def on_step(scalars: dict[str, float]) -> None:
            self.gradient_steps += 1
            self._hooks.on_gradient_step(level, scalars)

        auxiliary = [loss for e in self.extensions if (loss := e.auxiliary_loss(self, level)) is not None]
        return train_vae(
            self.hierarchy, level, data, epochs, beta_mode, self._phase.optimizer, self.generator,
            self.settings, self.loss_shaping(level), on_step=on_step, auxiliary=auxiliary,
        )

    def _grid_diagnostics(self, level: int) -> dict[str, Any]:
        """Skill metrics and grid posteriors of the current model (argmax grid rollouts from reset): record fields."""
        env = self._env(len(self.grid))
        batch, _ = rollout(self.hierarchy, level, self.grid, env, generator=self.generator)
        self.count_env_steps(batch.n_steps)
        self._reset_batch = batch if level > 1 else None
        # Travel is the change of the env's declared position (x on CartPole-mod); envs that declare
        # none, or cannot report their final state, get no travel statistics.
        metrics = skill_metrics(self.hierarchy, level, env, self.grid, rollout_batch=batch)
        mu, logvar = grid_posteriors(self.hierarchy, level, batch)
        return {"metrics": metrics, "grid_mu": mu.numpy(), "grid_logvar": logvar.numpy(),
                "grid_lengths": batch.lengths.numpy()}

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
            "numpy_rng": rng_to_tensors(self.rng),
            "torch_rng": self.generator.get_state(),
            "cycle_of_model": -2 if self._cycle_of_model is None else self._cycle_of_model,
            "cycle_model": None if self._cycle_model is None else self._cycle_model.state_dict(),
            "phase": None,
            "reset_batch": None if self._reset_batch is None else self._reset_batch.to_dict(),
            "extensions": {type(e).name: e.state_dict() for e in self.extensions},
        }
        if phase is not None:
            out["phase"] = {
                "optimizer": phase.optimizer.state_dict(),
                "old_model": None if phase.old_model is None else phase.old_model.state_dict(),
                "old_is_cycle_model": phase.old_model is not None and phase.old_model is self._cycle_model,
                "pending": None if phase.pending is None else phase.pending.to_dict(),
                "pending_epochs": phase.pending_epochs,
                "beta_mode": phase.beta_mode,
            }
        return out

    def load_state_dict(self, state: dict[str, Any], strict: bool = True) -> None:
        """Restore a :meth:`state_dict` (the hierarchy's weights must already be loaded)."""
        del strict  # every key is required; a missing one raises KeyError naming it
        self.phase_index = int(state["phase_index"])
        self.iteration = int(state["iteration"])
        self.env_steps = int(state["env_steps"])
        self.gradient_steps = int(state["gradient_steps"])
        rng_from_tensors(self.rng, state["numpy_rng"])
        self.generator.set_state(state["torch_rng"])
        cycle = int(state["cycle_of_model"])
        self._cycle_of_model = None if cycle == -2 else cycle
        self._cycle_model = None
        if state["cycle_model"] is not None:
            self._cycle_model = frozen_copy(self.hierarchy)
            self._cycle_model.load_state_dict(state["cycle_model"])
        self._phase = None
        saved_batch = state.get("reset_batch")
        if state["phase"] is None:
            saved_batch = None  # zips saved at a phase boundary before it was dropped at the phase's end
        self._reset_batch = None if saved_batch is None else TrajectoryBatch.from_dict(saved_batch)
        saved = state["phase"]
        # Checkpoints from before the extensions kept the guard's reference in the phase state.
        extension_states = dict(state.get("extensions") or {})
        if saved is not None and saved.get("guard_reference") is not None:
            extension_states.setdefault("composition_guard", {"reference": saved["guard_reference"]})
        for extension in self.extensions:
            extension.load_state_dict(extension_states.get(type(extension).name, {}))
        if saved is not None and not self.done:
            phase = self.schedule[self.phase_index]
            old = None
            if saved["old_model"] is not None:
                if saved["old_is_cycle_model"]:
                    old = self._cycle_model
                else:
                    old = frozen_copy(self.hierarchy)
                    old.load_state_dict(saved["old_model"])
            optimizer = make_optimizer(self.hierarchy, phase.level, self.settings.learning_rate)
            optimizer.load_state_dict(saved["optimizer"])
            self._phase = PhaseState(
                optimizer=optimizer,
                old_model=old,
                pending=None if saved["pending"] is None else TrajectoryBatch.from_dict(saved["pending"]),
                pending_epochs=int(saved["pending_epochs"]),
                beta_mode=as_beta_mode(saved["beta_mode"]),
            )
