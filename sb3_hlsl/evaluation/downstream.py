"""Evaluating downstream agents on a task, in the task's own units (primitive steps, true returns).

The episode loop is SB3's :func:`~stable_baselines3.common.evaluation.evaluate_policy`, so an agent
is evaluated exactly as ``EvalCallback`` and rl-zoo would evaluate it (recurrent state and
``episode_start`` handled, episodes counted from ``Monitor``'s ``info["episode"]``). Two things are
added on top: each episode gets its own reset seed, so a benchmark's evaluation episodes are the
same for every agent, and the task's success flag is recorded through ``evaluate_policy``'s
per-step ``callback``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.type_aliases import PolicyPredictor
from stable_baselines3.common.vec_env import DummyVecEnv

__all__ = ["evaluate_task"]


class _SeedEachEpisode(gym.Wrapper):
    """Reset episode ``k`` of the evaluation with seed ``seed + k``, whatever seed the caller passes.

    ``evaluate_policy`` resets its VecEnv once and then relies on the VecEnv's auto-reset, which
    passes no seed, so without this the episodes after the first would follow the env's RNG stream
    and their start states would depend on how long the earlier episodes ran (i.e. on the agent).

    :param env: the env to evaluate.
    :param seed: the first episode's seed.
    """

    def __init__(self, env: gym.Env, seed: int) -> None:
        super().__init__(env)
        self._next_seed = int(seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        seed = self._next_seed
        self._next_seed += 1
        return self.env.reset(seed=seed, options=options)


def evaluate_task(agent: PolicyPredictor, env: gym.Env, n_episodes: int, seed: int) -> tuple[list[float], list[bool]]:
    """Greedy episode returns and successes of ``agent`` on ``env``, through SB3's ``evaluate_policy``.

    ``env`` must have a ``Monitor`` INSIDE any ``SkillWrapper`` (``SkillWrapper(Monitor(task))``), so
    the return read from ``info["episode"]`` is the task's, whatever the agent's step size; success
    is the task's ``info["is_success"]`` at the last step (False where the task reports none).
    Episode ``k`` is reset with ``seed + k``.

    The agent is called as SB3 calls it, ``agent.predict(obs, state=..., episode_start=...,
    deterministic=True)`` on a batch of one observation (``evaluate_policy`` wraps ``env`` in a
    ``DummyVecEnv``), and must return a batch of one action: any SB3 algorithm or policy does.
    The env is auto-reset (with seed ``seed + n_episodes``) after the last episode and not closed.

    :param agent: the agent to evaluate (anything with SB3's ``predict``).
    :param env: the task env, with a ``Monitor`` inside its skill wrapper.
    :param n_episodes: episodes to run (none gives two empty lists).
    :param seed: the first episode's reset seed.
    :return: (returns, successes): the task return and the success flag of each episode, in order.
    """
    # evaluate_policy would only warn without a Monitor and then sum the rewards it sees; with a
    # skill wrapper those can be discounted (gamma) and its episode lengths count skills, so a
    # missing Monitor is an error here, as it always was.
    if not is_wrapped(env, Monitor):
        raise ValueError("evaluate_task needs a Monitor inside the env (SkillWrapper(Monitor(env), ...))")
    if n_episodes < 1:
        return [], []
    successes: list[bool] = []

    def record_success(locals_: dict[str, Any], _globals: dict[str, Any]) -> None:
        # The same test evaluate_policy uses to count an episode with a Monitor: a "done" that
        # carries the Monitor's episode record. A done without one (a wrapper above the Monitor
        # ending the episode early) is not an episode end for evaluate_policy, so not for us.
        # The info is the last step's (DummyVecEnv keeps the reset's info apart), so it has the
        # task's final is_success.
        info = locals_["info"]
        if locals_["done"] and "episode" in info:
            successes.append(bool(info.get("is_success", False)))

    vec_env = DummyVecEnv([lambda: _SeedEachEpisode(env, seed)])
    returns, _ = evaluate_policy(
        agent,
        vec_env,
        n_eval_episodes=n_episodes,
        deterministic=True,
        callback=record_success,
        return_episode_rewards=True,
        warn=False,
    )
    assert isinstance(returns, list)  # return_episode_rewards=True: per-episode lists, not the mean
    assert len(returns) == len(successes) == n_episodes, (len(returns), len(successes), n_episodes)
    return [float(r) for r in returns], successes
