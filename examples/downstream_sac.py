"""SAC on learned skills, the recommended downstream agent (docs/downstream.md).

Usage::

    python examples/downstream_sac.py                                  # trains a quick model first (~5 s)
    python examples/downstream_sac.py --model runs/skills/hlsl.zip --level 1 --budget 200000   # ~96% of the controller

See ``_downstream.py`` for the env stack (Monitor inside the SkillWrapper) and the budget.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import gymnasium as gym
from _downstream import run
from stable_baselines3 import SAC

from sb3_hlsl.hyperparams import skill_agent_kwargs


def make_agent(args: argparse.Namespace, make_env: Callable[[], gym.Env]) -> SAC:
    env = make_env()
    # One agent step is a whole skill: discount per primitive step; learning starts after 50 skills.
    return SAC("MlpPolicy", env, **skill_agent_kwargs(env, "SAC"), seed=args.seed, device="cpu", verbose=0)


def main(argv: list[str] | None = None) -> dict[str, float]:
    return run("SAC", __doc__, argv, make_agent)


if __name__ == "__main__":
    main()
