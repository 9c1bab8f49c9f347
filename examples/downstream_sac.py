"""SAC on learned skills: the off-policy counterpart of downstream_ppo.py.

Usage::

    python examples/downstream_sac.py                                  # trains a quick model first (~5 s)
    python examples/downstream_sac.py --model runs/skills/hlsl.zip --level 3 --budget 200000

See ``_downstream.py`` for the env stack (Monitor inside the SkillWrapper) and the budget.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import gymnasium as gym
from _downstream import run
from stable_baselines3 import SAC


def make_agent(args: argparse.Namespace, make_env: Callable[[], gym.Env]) -> SAC:
    env = make_env()
    skill_steps = env.skill_steps  # type: ignore[attr-defined]
    # One agent step is a whole skill: discount per skill (0.99 per 7 primitive steps); start
    # learning after a few dozen skills, one gradient step per skill.
    return SAC(
        "MlpPolicy", env, learning_starts=50, batch_size=64, buffer_size=100_000, train_freq=1, gradient_steps=1,
        gamma=0.99 ** (skill_steps / 7), learning_rate=1e-3, seed=args.seed, device="cpu", verbose=0,
    )


def main(argv: list[str] | None = None) -> dict[str, float]:
    return run("SAC", __doc__, argv, make_agent)


if __name__ == "__main__":
    main()
