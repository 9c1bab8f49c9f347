"""What a planner chooses between at each decision: skill codes of one level, or primitive action sequences.

Both kinds are a fixed, finite set of K candidates that are run for ``steps`` primitive steps, and
both act through a *runner*: B copies, each following candidate ``index[b]``, one batched call per
primitive step. The planner runs all K candidates at once on K copies of the state to score them,
then the chosen one on the real env, through the same runner code, so what was simulated is what
is executed.

- :class:`SkillCandidates`: the level-L skills on a ``grid_points x grid_points`` grid of
  :class:`~sb3_hlsl.wrappers.SkillWrapper`'s action box (``z = latent_scale * a``, the square the
  skills were trained on), run through :class:`~sb3_hlsl.model.skill_stack.SkillStack` exactly as
  the wrapper and ``HLSL.predict`` run them.
- :class:`PrimitiveCandidates`: every sequence of ``steps`` primitive actions (2^7 = 128 for
  CartPole-mod at 7 steps): the same search over the env's own actions, the yardstick that skill
  expressivity is a share of.
"""

from __future__ import annotations

import itertools
from typing import Any, Protocol

import numpy as np
import torch

from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.model.latent import DEFAULT_LATENT_SCALE
from sb3_hlsl.model.skill_stack import SkillStack
from sb3_hlsl.wrappers import check_skill_level, default_skill_steps

__all__ = ["Candidates", "PrimitiveCandidates", "SkillCandidates"]

#: the most primitive sequences a planner will enumerate (2^12)
MAX_SEQUENCES = 4096


class Runner(Protocol):
    """B copies following their candidates: ``act`` gives the next primitive action of each."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(B, D) observations -> (B,) int64 actions (or (B, A) in the env's units); advances every copy."""

    def state(self) -> tuple[np.ndarray, ...]:
        """What :meth:`Candidates.resume` needs to continue these copies (arrays with B rows)."""


class Candidates(Protocol):
    """A finite set of K candidates, each run for ``steps`` primitive steps per decision."""

    size: int
    steps: int

    def start(self, index: np.ndarray) -> Runner:
        """Runners at step 0 of candidates ``index`` (B,)."""

    def resume(self, index: np.ndarray, state: tuple[np.ndarray, ...]) -> Runner:
        """Runners of candidates ``index`` continued from a :meth:`Runner.state`."""

    def describe(self, index: int) -> Any:
        """What candidate ``index`` is (a code, an action sequence), for logs and tests."""


class _SkillRunner:
    def __init__(self, stack: SkillStack, deterministic: bool) -> None:
        self.stack = stack
        self.deterministic = deterministic

    def act(self, obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            actions, _ = self.stack.act(torch.from_numpy(np.asarray(obs, dtype=np.float32)), self.deterministic)
        return self.stack.hierarchy.actions.to_env(actions.numpy())

    def state(self) -> tuple[np.ndarray, ...]:
        codes, steps = self.stack.state()
        return codes.numpy(), steps.numpy()


class SkillCandidates:
    """Level-``level`` skills on a grid of the wrapper's action box, held ``steps`` primitive steps each.

    :param hierarchy: the trained skills (an ``HLSL`` model's ``hierarchy``).
    :param level: the skill level (1 .. n_levels).
    :param steps: primitive steps per decision (default: the level's natural horizon, as in
        :class:`~sb3_hlsl.wrappers.SkillWrapper`: 7, 49, 490).
    :param grid_points: grid points per latent dimension (9: 81 skills of a 2-D latent).
    :param latent_scale: ``z = latent_scale * a`` for ``a`` on the grid of ``[-1, 1]^d``.
    :param codes: (K, latent) codes to choose between instead of the grid.
    :param deterministic: argmax primitive actions (as in training) or sampled ones.
    """

    def __init__(
        self,
        hierarchy: SkillHierarchy,
        level: int,
        steps: int | None = None,
        grid_points: int = 9,
        latent_scale: float = DEFAULT_LATENT_SCALE,
        codes: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> None:
        if not isinstance(hierarchy, SkillHierarchy):
            raise TypeError(f"hierarchy must be a SkillHierarchy (model.hierarchy), got {type(hierarchy).__name__}")
        n_levels = hierarchy.n_levels
        cfg = hierarchy.config
        self.hierarchy = hierarchy
        self.level = check_skill_level(level, n_levels)
        self.steps = default_skill_steps(n_levels, cfg.chunk_length, cfg.n_chunks, self.level) if steps is None \
            else int(steps)
        if self.steps < 1:
            raise ValueError(f"steps (the decision interval) must be >= 1 primitive step, got {steps!r}")
        if codes is None:
            if not isinstance(grid_points, int | np.integer) or grid_points < 1:
                raise ValueError(f"grid_points must be a positive integer, got {grid_points!r}")
            if not latent_scale > 0:
                raise ValueError(f"latent_scale must be > 0, got {latent_scale!r}")
            axis = np.linspace(-1.0, 1.0, int(grid_points)) if grid_points > 1 else np.zeros(1)
            mesh = np.meshgrid(*([axis] * hierarchy.latent_dim), indexing="ij")
            codes = latent_scale * np.stack([m.reshape(-1) for m in mesh], axis=1)
        codes = np.asarray(codes, dtype=np.float32)
        if codes.ndim != 2 or codes.shape[1] != hierarchy.latent_dim or codes.shape[0] < 1:
            raise ValueError(f"codes must have shape (K, {hierarchy.latent_dim}) with K >= 1, got {codes.shape}")
        if not np.isfinite(codes).all():
            raise ValueError("codes contain NaN or inf")
        self.codes = torch.from_numpy(codes.copy())  # (K, latent)
        self.size = int(codes.shape[0])
        self.deterministic = deterministic

    def start(self, index: np.ndarray) -> _SkillRunner:
        return _SkillRunner(SkillStack(self.hierarchy, self.level, self.codes[torch.as_tensor(index)]),
                            self.deterministic)

    def resume(self, index: np.ndarray, state: tuple[np.ndarray, ...]) -> _SkillRunner:
        runner = self.start(index)
        codes, steps = state
        runner.stack.load_state(torch.as_tensor(codes), torch.as_tensor(steps))
        return runner

    def describe(self, index: int) -> np.ndarray:
        return self.codes[int(index)].numpy().copy()

    def __repr__(self) -> str:
        return f"SkillCandidates(level={self.level}, steps={self.steps}, size={self.size})"


class _SequenceRunner:
    def __init__(self, sequences: np.ndarray, index: np.ndarray, t: np.ndarray) -> None:
        self.sequences = sequences
        self.index = np.asarray(index, dtype=np.int64)
        self.t = np.asarray(t, dtype=np.int64).copy()

    def act(self, obs: np.ndarray) -> np.ndarray:
        del obs  # open loop: a sequence does not look at the state
        length = self.sequences.shape[1]
        actions = self.sequences[self.index, np.minimum(self.t, length - 1)]
        self.t += 1
        return actions

    def state(self) -> tuple[np.ndarray, ...]:
        return (self.t.copy(),)


class PrimitiveCandidates:
    """Every sequence of ``steps`` primitive actions, each held for one step: ``n_actions ** steps`` candidates.

    :param n_actions: the env's number of discrete actions.
    :param steps: the sequence length, which is the decision interval (7: the primitive skill's length).
    """

    def __init__(self, n_actions: int, steps: int = 7) -> None:
        if not isinstance(n_actions, int | np.integer) or n_actions < 2:
            raise ValueError(f"n_actions must be an integer >= 2, got {n_actions!r}")
        if not isinstance(steps, int | np.integer) or steps < 1:
            raise ValueError(f"steps must be a positive integer, got {steps!r}")
        if n_actions**steps > MAX_SEQUENCES:
            raise ValueError(
                f"{n_actions}^{steps} = {n_actions**steps} sequences is more than the {MAX_SEQUENCES} a planner "
                "enumerates: use fewer steps"
            )
        self.sequences = np.array(list(itertools.product(range(int(n_actions)), repeat=int(steps))), dtype=np.int64)
        self.size = int(self.sequences.shape[0])
        self.steps = int(steps)

    def start(self, index: np.ndarray) -> _SequenceRunner:
        index = np.asarray(index, dtype=np.int64)
        return _SequenceRunner(self.sequences, index, np.zeros(index.shape[0], dtype=np.int64))

    def resume(self, index: np.ndarray, state: tuple[np.ndarray, ...]) -> _SequenceRunner:
        return _SequenceRunner(self.sequences, index, state[0])

    def describe(self, index: int) -> np.ndarray:
        return self.sequences[int(index)].copy()

    def __repr__(self) -> str:
        return f"PrimitiveCandidates(steps={self.steps}, size={self.size})"
