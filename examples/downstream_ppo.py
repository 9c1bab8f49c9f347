"""PPO on learned skills: a downstream task solved by choosing HLSL skills instead of primitive actions.

Usage::

    python examples/downstream_ppo.py                                  # trains a quick model first (~5 s)
    python examples/downstream_ppo.py --model runs/skills/hlsl.zip --level 1 --budget 200000

See ``_downstream.py`` for the env stack (Monitor inside the SkillWrapper) and the budget.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import gymnasium as gym
from _downstream import run
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_hlsl.hyperparams import skill_agent_kwargs


def make_agent(args: argparse.Namespace, make_env: Callable[[], gym.Env]) -> PPO:
    vec = DummyVecEnv([make_env for _ in range(args.n_envs)])
    # One agent step is a whole skill: discount per primitive step, rollouts of about 2048 primitive steps,
    # otherwise rl-zoo3's CartPole-v1 recipe (docs/downstream.md).
    kwargs = skill_agent_kwargs(vec, "PPO", n_envs=args.n_envs)
    return PPO("MlpPolicy", vec, **kwargs, seed=args.seed, device="cpu", verbose=0)


def main(argv: list[str] | None = None) -> dict[str, float]:
    return run("PPO", __doc__, argv, make_agent)


if __name__ == "__main__":
    main()
