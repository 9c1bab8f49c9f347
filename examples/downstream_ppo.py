"""PPO on learned skills: a downstream task solved by choosing HLSL skills instead of primitive actions.

Usage::

    python examples/downstream_ppo.py                                  # trains a quick model first (~5 s)
    python examples/downstream_ppo.py --model runs/skills/hlsl.zip --level 3 --budget 200000

See ``_downstream.py`` for the env stack (Monitor inside the SkillWrapper) and the budget.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import gymnasium as gym
from _downstream import run
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv


def make_agent(args: argparse.Namespace, make_env: Callable[[], gym.Env]) -> PPO:
    vec = DummyVecEnv([make_env for _ in range(args.n_envs)])
    skill_steps = vec.envs[0].skill_steps  # type: ignore[attr-defined]
    # One agent step is a whole skill: discount per skill (0.99 per 7 primitive steps) and collect
    # rollouts of about 2048 primitive steps, but never fewer than 32 transitions per update.
    n_steps = max(8, 2048 // (skill_steps * args.n_envs))
    return PPO(
        "MlpPolicy", vec, n_steps=n_steps, batch_size=min(64, n_steps * args.n_envs // 2),
        gamma=0.99 ** (skill_steps / 7), gae_lambda=0.95, learning_rate=1e-3 if skill_steps > 7 else 3e-4,
        seed=args.seed, device="cpu", verbose=0,
    )


def main(argv: list[str] | None = None) -> dict[str, float]:
    return run("PPO", __doc__, argv, make_agent)


if __name__ == "__main__":
    main()
