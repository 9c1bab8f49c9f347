"""Evaluating downstream agents on a task, in the task's own units (primitive steps, true returns)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym


def evaluate_task(agent: Any, env: gym.Env, n_episodes: int, seed: int) -> tuple[list[float], list[bool]]:
    """Greedy episode returns and successes of ``agent`` on ``env``.

    ``env`` must have a ``Monitor`` INSIDE any ``SkillWrapper`` (``SkillWrapper(Monitor(task))``), so
    the return read from ``info["episode"]`` is the task's, whatever the agent's step size; success
    is the task's ``info["is_success"]`` at the last step. Episode ``k`` is reset with ``seed + k``.
    """
    returns, successes = [], []
    for k in range(n_episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        info: dict[str, Any] = {}
        while not done:
            action, _ = agent.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        if "episode" not in info:
            raise ValueError("evaluate_task needs a Monitor inside the env (SkillWrapper(Monitor(env), ...))")
        returns.append(float(info["episode"]["r"]))
        successes.append(bool(info.get("is_success", False)))
    return returns, successes
