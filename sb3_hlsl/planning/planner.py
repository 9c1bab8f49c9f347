"""SkillPlanner: choose skills by simulating every candidate from a copy of the current state.

The search is **greedy over a fixed grid**, one decision at a time: at each decision the planner
copies the env's state into K copies of a batched simulator (:func:`~sb3_hlsl.envs.make_batch_env`,
CartPole-mod's NumPy twin), runs all K candidates (the 81 skills of a 9 x 9 grid, or the 128
primitive 7-step sequences) for one decision interval in one batched loop, scores each by the
task's reward plus its cost-to-go (:mod:`~sb3_hlsl.planning.task`), and executes the best. Why not
CEM or MPPI (as DADS uses): the latent space is 2-D and bounded, so a 9 x 9 grid already covers
it at the resolution the skills vary on, costs one batched rollout, and has no sampling noise, so
the same model gets the same score every time, which is what an evaluation needs. Deeper
lookahead is the cost-to-go's job: K^2 rollouts for two decisions is 6561 copies for 98 steps at
level 2, for a gain the value already gives.

Two uses:

- **evaluation** (:meth:`SkillPlanner.evaluate`, :func:`~sb3_hlsl.planning.skill_expressivity`):
  episodes on the real Gymnasium task env, planning from its exact state (``get_state``), scored by
  the env's own rewards. With deterministic skills the executed decision is exactly the simulated
  one, so the score measures what the skills can do, not how well an agent learned to use them.
- **a zero-shot agent** (:meth:`SkillPlanner.predict`): SB3's ``predict`` signature, one primitive
  action per call, planning from the observation at every decision (for CartPole-mod the
  observation is the state, rounded to float32), so ``evaluate_policy`` and
  :func:`~sb3_hlsl.evaluation.downstream.evaluate_task` run it like a trained agent.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_hlsl.envs.base import BatchEnv
from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.envs.cartpole_mod import CartPoleModEnv
from sb3_hlsl.planning.candidates import Candidates, PrimitiveCandidates, SkillCandidates
from sb3_hlsl.planning.task import PlanningTask
from sb3_hlsl.wrappers import Interrupt, check_interrupt

__all__ = ["FALL_SCORE", "PlannerEvaluation", "SkillPlanner"]

#: the score of a candidate that drops the pole, plus the steps it lasted: below any that stays up
FALL_SCORE = -1e9

#: ``state_fn(observations (n, D)) -> states (n, S)``: what ``predict`` plans from
StateFn = Callable[[np.ndarray], np.ndarray]


@dataclass
class PlannerEvaluation:
    """Episodes of a planner on its task's env.

    :param returns: the env's return of each episode.
    :param successes: the env's ``info["is_success"]`` at each episode's end.
    :param lengths: primitive steps of each episode.
    :param decisions: decisions made in all episodes.
    :param seconds: wall time of all episodes.
    :param chosen: per episode, the candidate index of each decision.
    """

    returns: list[float]
    successes: list[bool]
    lengths: list[int]
    decisions: int
    seconds: float
    chosen: list[list[int]] = field(default_factory=list)

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns)) if self.returns else float("nan")

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.successes)) if self.successes else float("nan")


class SkillPlanner:
    """A manager that picks, every ``candidates.steps`` primitive steps, the candidate that simulates best.

    ::

        model = HLSL.load("hlsl.zip")
        planner = SkillPlanner.for_level(model, level=2, task=hold_task(3.0))   # 81 skills, every 49 steps
        print(planner.evaluate(n_episodes=5, seed=0).mean_return)             # the controller gets ~905
        action, state = planner.predict(obs, state)                           # as an agent, step by step

    :param candidates: what to choose between (:class:`SkillCandidates`, :class:`PrimitiveCandidates`).
    :param task: the reward, goal and cost-to-go (:func:`~sb3_hlsl.planning.hold_task`, ...).
    :param state_fn: how :meth:`predict` gets the env's state from an observation (default: the
        observation itself, which is exact for CartPole-mod; other envs must pass one).
    :param lookahead: decisions simulated ahead: 1 (greedy) or 2 (each of the ``beam`` best first
        decisions is followed by the best second one).
    :param beam: how many first decisions a two-decision lookahead looks past.
    :param interrupt: None, or a predicate of the observation that ends a decision early (as
        :class:`~sb3_hlsl.wrappers.SkillWrapper`'s ``interrupt``): the simulator scores a candidate
        that trips it by what it gathered up to there plus the value where it stopped, and
        execution re-plans from there. It is called on batches ``(n, D)`` and must return ``(n,)``
        booleans (:class:`~sb3_hlsl.wrappers.ObservationBound` does).
    """

    def __init__(
        self,
        candidates: Candidates,
        task: PlanningTask,
        state_fn: StateFn | None = None,
        lookahead: int = 1,
        beam: int = 8,
        interrupt: Interrupt | None = None,
    ) -> None:
        if not isinstance(task, PlanningTask):
            raise TypeError(f"task must be a PlanningTask (hold_task(), travel_task(), ...), got {type(task).__name__}")
        for name in ("start", "resume", "size", "steps"):
            if not hasattr(candidates, name):
                raise TypeError(f"candidates must be SkillCandidates or PrimitiveCandidates, got {type(candidates)!r}")
        if state_fn is not None and not callable(state_fn):
            raise TypeError(f"state_fn must be callable or None, got {type(state_fn).__name__}")
        if lookahead not in (1, 2):
            raise ValueError(f"lookahead must be 1 or 2 decisions, got {lookahead!r}")
        if not isinstance(beam, int) or beam < 1:
            raise ValueError(f"beam must be a positive integer, got {beam!r}")
        self.interrupt = check_interrupt(interrupt)
        self.candidates = candidates
        self.task = task
        self.lookahead = lookahead
        self.beam = beam
        self.env = self._make_env()
        self.state_fn = state_fn
        self._sims: dict[int, BatchEnv] = {}

    @classmethod
    def for_level(
        cls, model: Any, level: int, task: PlanningTask, steps: int | None = None, grid_points: int = 9, **kwargs: Any
    ) -> SkillPlanner:
        """A planner over ``model``'s level-``level`` skills (``model``: an ``HLSL`` or its ``hierarchy``)."""
        hierarchy = getattr(model, "hierarchy", model)
        extra = {k: kwargs.pop(k) for k in ("latent_scale", "codes", "deterministic") if k in kwargs}
        return cls(SkillCandidates(hierarchy, level, steps, grid_points, **extra), task, **kwargs)

    @classmethod
    def primitive(cls, task: PlanningTask, steps: int = 7, **kwargs: Any) -> SkillPlanner:
        """The same planner over every primitive action sequence of ``steps`` steps (the yardstick)."""
        probe = gym.make(task.env_id, **task.env_kwargs)
        try:
            space = probe.action_space
            if not isinstance(space, gym.spaces.Discrete):
                raise TypeError(f"the primitive planner needs a Discrete action space, got {space}")
            n_actions = int(space.n)
        finally:
            probe.close()
        return cls(PrimitiveCandidates(n_actions, steps), task, **kwargs)

    def _make_env(self) -> gym.Env:
        env = gym.make(self.task.env_id, **self.task.env_kwargs)
        base = env.unwrapped
        if not (callable(getattr(base, "get_state", None)) and callable(getattr(base, "set_state", None))):
            env.close()
            raise ValueError(
                f"the planner simulates candidates from a copy of the state, but {type(base).__name__} "
                f"({self.task.env_id}) has no get_state()/set_state(): use an env whose state can be copied and set "
                "(CartPole-mod and its tasks)"
            )
        if isinstance(self.candidates, SkillCandidates):
            hierarchy = self.candidates.hierarchy
            space = env.observation_space
            if not isinstance(space, gym.spaces.Box) or space.shape != (hierarchy.obs_dim,):
                env.close()
                raise ValueError(
                    f"the task's env {self.task.env_id} has observations {space}, but the skills were trained on "
                    f"{hierarchy.obs_dim}-dimensional ones: plan on the env they were trained on"
                )
        return env

    def _simulator(self, n: int) -> BatchEnv:
        if n not in self._sims:
            self._sims[n] = make_batch_env(self.env, n, time_limit=False)
        return self._sims[n]

    # ------------------------------------------------------------------ search
    def _simulate(
        self, states: np.ndarray, index: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Run candidate ``index[i]`` from ``states[i]`` for one decision, all rows at once.

        Returns ``(score (m,), reward (m,), end states (m, S), open (m,))``: ``reward`` is what the
        decision gathered (the score without the value), ``open`` is True where the copy is still
        up and short of the goal, so a further decision can follow from its end state.
        """
        b = states.shape[0]
        sim = self._simulator(b)
        obs = sim.set_state(states)
        runner = self.candidates.start(index)
        reward = np.zeros(b)
        steps = np.zeros(b)
        alive = np.ones(b, dtype=bool)
        fallen = np.zeros(b, dtype=bool)
        cut = np.zeros(b, dtype=bool)  # interrupted: stopped early, upright and short of the goal
        task = self.task
        for t in range(self.candidates.steps):
            actions = runner.act(obs)
            obs, terminated = sim.step(actions, alive)
            fell = terminated & alive
            reward += np.where(alive, task.reward(obs, fell), 0.0)
            steps += alive
            done = fell.copy()
            if task.goal is not None:
                done |= task.goal(obs) & alive
            fallen |= fell
            alive &= ~done
            if self.interrupt is not None and t + 1 < self.candidates.steps:
                stop = self._interrupts(obs) & alive
                cut |= stop
                alive &= ~stop
            if not alive.any():
                break
        end = sim.get_state()
        score = reward.copy()
        going = alive | cut
        if task.value is not None and going.any():
            score[going] += task.value(end[going])
        score[fallen] = FALL_SCORE + steps[fallen]
        return score, reward, end, going

    def _interrupts(self, obs: np.ndarray) -> np.ndarray:
        """The interrupt predicate on a batch ``(n, D)``, checked to give ``(n,)`` booleans."""
        assert self.interrupt is not None
        verdict = np.asarray(self.interrupt(obs))
        if verdict.shape != (obs.shape[0],):
            raise ValueError(
                f"the planner calls interrupt on a batch of observations {obs.shape} and needs {obs.shape[0]} "
                f"booleans, got shape {verdict.shape}: index the observation as obs[..., i] (ObservationBound does)"
            )
        return verdict.astype(bool)

    def scores(self, states: np.ndarray) -> np.ndarray:
        """Score every candidate from every state: (n, S) -> (n, K) (see :mod:`~sb3_hlsl.planning.task`).

        With ``lookahead=2`` the ``beam`` best first decisions of each state are scored again as
        their reward plus the best second decision from where they end; the others score -inf,
        so only re-scored decisions can be chosen.
        """
        s = np.asarray(states, dtype=np.float64)
        if s.ndim == 1:
            s = s[None]
        if s.ndim != 2 or not np.isfinite(s).all():
            raise ValueError(f"states must be a finite (n, S) array, got shape {np.shape(states)}")
        k, n = self.candidates.size, s.shape[0]
        first, reward, end, open_ = self._simulate(np.repeat(s, k, axis=0), np.tile(np.arange(k), n))
        score = first.reshape(n, k)
        if self.lookahead == 1:
            return score
        beam = min(self.beam, k)
        top = np.argsort(-score, axis=1, kind="stable")[:, :beam]  # (n, beam) first decisions to look past
        rows = (np.arange(n)[:, None] * k + top).reshape(-1)  # their rows in the first simulation
        second = self._simulate(np.repeat(end[rows], k, axis=0), np.tile(np.arange(k), n * beam))[0]
        best_second = second.reshape(n * beam, k).max(axis=1)
        # an open first decision: what it gathered plus the best second; a fall or the goal: its own score
        total = np.where(open_[rows], reward[rows] + best_second, first[rows]).reshape(n, beam)
        deep = np.full((n, k), -np.inf)
        np.put_along_axis(deep, top, total, axis=1)
        return deep

    def plan(self, states: np.ndarray) -> np.ndarray:
        """The best candidate from each state: (n, S) -> (n,) indices (ties: the lowest index)."""
        return self.scores(states).argmax(axis=1)

    # ------------------------------------------------------------------ acting
    def _states_from(self, obs: np.ndarray) -> np.ndarray:
        if self.state_fn is not None:
            return np.asarray(self.state_fn(obs), dtype=np.float64)
        if isinstance(self.env.unwrapped, CartPoleModEnv):
            return obs.astype(np.float64)  # CartPole-mod's observation is its state
        raise ValueError(
            f"predict plans from the env's state, and {type(self.env.unwrapped).__name__}'s observation is not its "
            "state: pass state_fn=... to SkillPlanner"
        )

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """SB3's ``predict``: the primitive action for ``observation`` (D,) or (n, D), and the plan in force.

        The state is ``(candidate index (n,), steps into the decision (n,), runner arrays...)``; pass
        it back unchanged. A new decision is made every ``candidates.steps`` steps and wherever
        ``episode_start`` is True. ``deterministic`` is accepted for SB3's signature; the planner's
        choice is always the argmax (the skills act as the candidates say).
        """
        del deterministic
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        if single:
            obs = obs[None]
        space = self.env.observation_space
        if obs.ndim != 2 or obs.shape[1:] != space.shape:
            raise ValueError(f"observation must have shape {space.shape} or (n_envs, *{space.shape}), "
                             f"got {np.shape(observation)}")
        if not np.isfinite(obs).all():
            raise ValueError(f"observation contains NaN or inf: {obs}")
        n = obs.shape[0]
        if state is None:
            index, t, rows = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), None
            due = np.ones(n, dtype=bool)
        else:
            index, t = np.array(state[0], dtype=np.int64), np.array(state[1], dtype=np.int64)
            rows = state[2:]
            if index.shape != (n,) or t.shape != (n,):
                raise ValueError(f"state is for {index.shape[0]} envs, observation for {n}: pass state=None to start")
            due = t % self.candidates.steps == 0
            if self.interrupt is not None:
                due |= self._interrupts(obs)
        if episode_start is not None:
            due |= np.asarray(episode_start, dtype=bool).reshape(n)
        if due.any():
            index[due] = self.plan(self._states_from(obs[due]))
            t[due] = 0
        actions = np.zeros(n, dtype=np.int64)
        new_rows: list[tuple[np.ndarray, ...]] = []
        for i in range(n):  # n is the VecEnv's size (1 in evaluate_policy): one small runner per env
            if due[i] or rows is None:
                runner = self.candidates.start(index[i : i + 1])
            else:
                runner = self.candidates.resume(index[i : i + 1], tuple(r[i : i + 1] for r in rows))
            actions[i] = runner.act(obs[i : i + 1])[0]
            new_rows.append(runner.state())
        stacked = tuple(np.concatenate([r[j] for r in new_rows]) for j in range(len(new_rows[0])))
        new_state = (index, t + 1, *stacked)
        return (actions[0] if single else actions), new_state

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, n_episodes: int = 1, seed: int = 0, max_steps: int | None = None) -> PlannerEvaluation:
        """Run ``n_episodes`` episodes of the task env (episode k reset with ``seed + k``), planning from its state.

        Each decision reads the env's exact state (``unwrapped.get_state()``), scores every candidate
        in the simulator and runs the best on the env itself; the return is the env's.
        ``max_steps`` ends an episode early after that many primitive steps (None: the env decides).
        """
        if not isinstance(n_episodes, int | np.integer) or n_episodes < 1:
            raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")
        env = self.env
        start = time.perf_counter()
        returns, successes, lengths, chosen = [], [], [], []
        decisions = 0
        for episode in range(int(n_episodes)):
            obs, info = env.reset(seed=seed + episode)
            total, length, done = 0.0, 0, False
            picks: list[int] = []
            while not done:
                index = self.plan(env.unwrapped.get_state())  # type: ignore[attr-defined]
                picks.append(int(index[0]))
                decisions += 1
                runner = self.candidates.start(index)
                for t in range(self.candidates.steps):
                    action = runner.act(np.asarray(obs, dtype=np.float32)[None])[0]
                    step_action = action if np.ndim(action) else int(action)  # a box action stays a vector
                    obs, reward, terminated, truncated, info = env.step(step_action)
                    total += float(reward)
                    length += 1
                    done = bool(terminated or truncated) or (max_steps is not None and length >= max_steps)
                    if done:
                        break
                    if self.interrupt is not None and t + 1 < self.candidates.steps and bool(
                        self._interrupts(np.asarray(obs)[None])[0]
                    ):
                        break
            returns.append(total)
            successes.append(bool(info.get("is_success", False)))
            lengths.append(length)
            chosen.append(picks)
        return PlannerEvaluation(returns, successes, lengths, decisions, time.perf_counter() - start, chosen)

    def close(self) -> None:
        self.env.close()
        for sim in self._sims.values():
            sim.close()
        self._sims.clear()

    def __repr__(self) -> str:
        return f"SkillPlanner({self.candidates!r}, task={self.task.name!r})"
