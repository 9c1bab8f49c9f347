"""The composition anchor: retrain the primitives with the levels above in the loop (not in the paper)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from sb3_hlsl.envs import make_batch_env
from sb3_hlsl.envs.base import BatchEnv
from sb3_hlsl.extensions.base import Extension, ExtensionError, is_int_at_least, register_extension
from sb3_hlsl.sampling.rollout import rollout

if TYPE_CHECKING:
    from sb3_hlsl.model.hierarchy import SkillHierarchy
    from sb3_hlsl.training.records import IterationRecord
    from sb3_hlsl.training.schedule import Phase
    from sb3_hlsl.training.trainer import HLSLTrainer
    from sb3_hlsl.training.vae import AuxiliaryLoss

#: reset seed of the anchor's env copies and generators: its rollouts draw nothing from the run's streams
ANCHOR_SEED = 24680
#: a probability's floor inside the anchor's log (the old policy's argmax rollouts have p near 0 and 1)
PROB_FLOOR = 1e-6


@register_extension
@dataclass
class CompositionAnchor(Extension):
    """In the primitive retrainings, keep what the codes of the levels above make the primitive do.

    A primitive retraining (a level-1 phase bootstrapped on a higher level) trains pi_1(a | z1, s)
    on its own ELBO alone. Level 2 chooses its level-1 codes z1 = f_2(s, z2) with a decoder the
    retraining does not touch, so when the new primitive changes what a code does in the states
    level 2 visits, level 2's skills change under it; the next level-2 phase must relearn them,
    and level 3's, which sit on level 2, with them (issue 23: 4 of 5 large falls of level 2's hold
    were in primitive retrainings).

    This anchor puts the decoders above in the loop. At the phase start it rolls out every grid
    skill of every level >= 2 trained so far (argmax, from fixed reset states) and records, at each
    step, the state, the level-1 code the decoders above chose there, and the primitive's action
    probabilities. Every gradient step of the phase then adds ``weight`` x (the step's number of
    positions) anchor positions, drawn from those records, to the loss: the KL from the phase-start
    primitive to the new one at that state and code (continuous actions: the squared distance of
    the means in units of the policy's standard deviation). The gradient reaches level 1 only: the
    levels above are frozen in a primitive phase. The primitive still learns its own skills from
    its own data; it may change a code wherever the levels above never send it.

    Logs per iteration of a primitive retraining: ``positions`` (the records kept), ``kl`` (the mean
    anchor KL of the iteration's gradient steps; 0 with ``weight=0``) and ``level_L_agreement``: the
    share of level L's recorded positions where the new primitive's argmax action is the phase-start
    one (continuous: ``level_L_error``, the mean absolute change of the mean action). With
    ``weight=0`` it only measures: a run trains exactly as without it.

    :param weight: anchor positions per ELBO position in each gradient step (>= 0); 1 weighs the
        composition as much as the primitive's own data.
    :param positions: the most positions kept per level above (a uniform subset of its records).
    :param surviving_only: record only the rollouts that lasted their level's horizon: a rollout that
        fell ends with the actions that made it fall, which nothing should keep.
    """

    name = "composition_anchor"

    weight: float = 1.0
    positions: int = 20_000
    surviving_only: bool = True
    #: the phase's records: (N, obs_dim) states, (N, latent) level-1 codes, (N, n_actions or A) targets, (N,) level
    _records: dict[str, Tensor] | None = field(default=None, init=False, repr=False, compare=False)
    _generator: torch.Generator = field(default_factory=torch.Generator, init=False, repr=False, compare=False)
    _kl_sum: Tensor = field(default_factory=lambda: torch.zeros((), dtype=torch.float64), init=False, repr=False,
                            compare=False)
    _kl_count: int = field(default=0, init=False, repr=False, compare=False)
    _env: BatchEnv | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.weight, bool) or not isinstance(self.weight, int | float) or not self.weight >= 0.0:
            raise ExtensionError(
                f"CompositionAnchor.weight must be >= 0 (anchor positions per ELBO position), got {self.weight!r}"
            )
        self.weight = float(self.weight)
        if not is_int_at_least(self.positions, 1):
            raise ExtensionError(f"CompositionAnchor.positions must be an integer >= 1, got {self.positions!r}")
        if not isinstance(self.surviving_only, bool):
            raise ExtensionError(f"CompositionAnchor.surviving_only must be true or false, got {self.surviving_only!r}")

    def bind(self, trainer: HLSLTrainer) -> None:
        if trainer.hierarchy.n_levels < 2:
            raise ExtensionError("CompositionAnchor keeps what level 2 composes: it needs at least 2 levels")

    def on_env_change(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env = None

    @staticmethod
    def anchors(phase: Phase) -> bool:
        """Whether ``phase`` is a primitive retraining (level 1, bootstrapped on a level above)."""
        return phase.level == 1 and phase.bootstrap is not None

    # ------------------------------------------------------------------ the records
    def on_phase_start(self, trainer: HLSLTrainer, phase: Phase) -> None:
        self._records = self.record(trainer) if self.anchors(phase) else None
        self._generator = torch.Generator().manual_seed(ANCHOR_SEED + trainer.phase_index)
        self._kl_sum, self._kl_count = torch.zeros((), dtype=torch.float64), 0

    def record(self, trainer: HLSLTrainer) -> dict[str, Tensor]:
        """What the current model's levels >= 2 make the primitive do: states, level-1 codes, targets, level."""
        from sb3_hlsl.training.schedule import top_level_trained

        hierarchy, grid = trainer.hierarchy, trainer.grid
        if self._env is None:
            self._env = make_batch_env(trainer.env_template_or_raise(), len(grid), time_limit=False)
        parts: list[dict[str, Tensor]] = []
        for level in range(2, top_level_trained(trainer.schedule, trainer.phase_index) + 1):
            self._env.seed(ANCHOR_SEED)
            generator = torch.Generator().manual_seed(ANCHOR_SEED + level)
            batch, codes = rollout(hierarchy, level, grid, self._env, generator=generator, record_codes=True)
            trainer.count_env_steps(batch.n_steps)
            valid = batch.valid_mask()  # (B, T)
            if self.surviving_only and batch.terminated is not None:
                valid = valid & ~batch.terminated.unsqueeze(1)
            index = torch.nonzero(valid.reshape(-1)).squeeze(1)
            if len(index) > self.positions:
                index = index[torch.randperm(len(index), generator=generator)[: self.positions]]
            flat = len(grid) * batch.horizon
            parts.append({
                "observations": batch.observations.reshape(flat, -1)[index],
                "codes": codes[1].reshape(flat, -1)[index],
                "targets": batch.probs.reshape(flat, -1)[index],
                "levels": torch.full((len(index),), level, dtype=torch.long),
            })
        return {key: torch.cat([part[key] for part in parts]) for key in parts[0]} if parts else {}

    # ------------------------------------------------------------------ the loss
    def auxiliary_loss(self, trainer: HLSLTrainer, level: int) -> AuxiliaryLoss | None:
        records = self._records
        if level != 1 or not records or len(records["levels"]) == 0 or self.weight == 0.0:
            return None
        hierarchy, n_records = trainer.hierarchy, len(records["levels"])

        def anchor_loss(n_positions: int) -> Tensor:
            m = max(1, round(self.weight * n_positions))
            index = torch.randint(n_records, (m,), generator=self._generator)
            per_position = self.divergence(
                hierarchy, records["observations"][index], records["codes"][index], records["targets"][index]
            )  # (m,)
            total = per_position.sum()
            self._kl_sum = self._kl_sum + total.detach()
            self._kl_count += m
            return total

        return anchor_loss

    @staticmethod
    def divergence(hierarchy: SkillHierarchy, observations: Tensor, codes: Tensor, targets: Tensor) -> Tensor:
        """(M,) float64: KL(phase-start policy || new policy) per position (continuous: the means' scaled distance)."""
        out = hierarchy.primitive_logits(observations, codes).double()
        if hierarchy.continuous:
            std = torch.exp(hierarchy.primitive_log_std().detach().double())  # (A,)
            return 0.5 * (((targets.double() - out) / std) ** 2).sum(-1)
        p = targets.double().clamp_min(PROB_FLOOR)
        return (p * (torch.log(p) - torch.log_softmax(out, dim=-1))).sum(-1)

    # ------------------------------------------------------------------ logs
    def on_iteration_end(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> None:
        records = self._records
        if not self.anchors(phase) or records is None:
            return
        n_records = len(records["levels"]) if records else 0
        record.log(self.name, "positions", float(n_records))
        if n_records == 0:
            return
        record.log(self.name, "kl", float(self._kl_sum) / self._kl_count if self._kl_count else 0.0)
        self._kl_sum, self._kl_count = torch.zeros((), dtype=torch.float64), 0
        hierarchy = trainer.hierarchy
        with torch.no_grad():
            now = hierarchy.primitive_policy(records["observations"], records["codes"])
        for level in sorted(set(records["levels"].tolist())):
            rows = records["levels"] == level
            if hierarchy.continuous:
                error = (now[rows] - records["targets"][rows]).abs().mean()
                record.log(self.name, f"level_{level}_error", float(error))
            else:
                same = now[rows].argmax(-1) == records["targets"][rows].argmax(-1)
                record.log(self.name, f"level_{level}_agreement", float(same.double().mean()))

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        return {
            "records": None if self._records is None else dict(self._records),
            "generator": self._generator.get_state(),
            "kl_sum": self._kl_sum.clone(),
            "kl_count": self._kl_count,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        records = state.get("records")
        self._records = None if records is None else {str(k): v for k, v in dict(records).items()}
        generator = state.get("generator")
        self._generator = torch.Generator()
        if generator is not None:
            self._generator.set_state(generator)
        self._kl_sum = torch.as_tensor(state.get("kl_sum", 0.0), dtype=torch.float64).clone()
        self._kl_count = int(state.get("kl_count", 0))
