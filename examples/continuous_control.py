"""Skills on a continuous-control env, then SAC on the env's own reward over them (docs/envs.md).

Usage::

    python examples/continuous_control.py                                      # MountainCarContinuous, quick (~1 min)
    python examples/continuous_control.py --schedule default --budget 100000   # the measured run: reaches the flag
    python examples/continuous_control.py --env Pendulum-v1
    python examples/continuous_control.py --env sb3_hlsl/Hopper-v5 --schedule default   # needs the mujoco extra

``sb3_hlsl/Hopper-v5`` is Gymnasium's Hopper-v5 with the torso's x observed (the networks do not
see it; the coverage and travel metrics read it). Slow envs get the env-scaled grid
(``env_scaled_kwargs``: measured speed -> grid size); fast ones keep the paper's 20 x 20.

The agent is SAC over ``SkillWrapper`` level 1 with ``skill_agent_kwargs``: one agent step is a
7-step skill, and its budget is counted in primitive steps, so the numbers compare with flat SAC
at the same budget. On MountainCarContinuous-v0 (default schedule, seed-0 model) this reached the
flag on 5 of 5 agent seeds within 50k primitive steps; flat PPO with SB3's defaults on 0 of 5.
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.monitor import Monitor

from sb3_hlsl import HLSL, SkillWrapper, env_scaled_kwargs, skill_agent_kwargs
from sb3_hlsl.evaluation.downstream import evaluate_task
from sb3_hlsl.wrappers import PrimitiveStepBudget


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="MountainCarContinuous-v0", help="a Box-action Gymnasium env id")
    parser.add_argument("--schedule", choices=["quick", "default"], default="quick",
                        help="HLSL schedule (quick: every level once, crude skills; default: the paper's)")
    parser.add_argument("--model", default=None, help="an HLSL zip to use instead of training one")
    parser.add_argument("--level", type=int, default=1, help="skill level the agent chooses (default 1)")
    parser.add_argument("--budget", type=int, default=10_000, help="SAC's budget in PRIMITIVE env steps")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="folder for the models (default: a temporary folder)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    out = pathlib.Path(args.out or tempfile.mkdtemp(prefix="continuous_control_"))
    out.mkdir(parents=True, exist_ok=True)

    model_path = args.model
    if model_path is None:
        scaled = env_scaled_kwargs(args.env)  # {"grid_points_per_dim": 20} unless the env is slow
        print(f"training HLSL on {args.env} ({args.schedule} schedule, {scaled})", flush=True)
        start = time.perf_counter()
        skills = HLSL(args.env, schedule=args.schedule, seed=args.seed, **scaled).learn()
        model_path = str(out / "hlsl.zip")
        skills.save(model_path)
        print(f"  {skills.num_timesteps:,} env steps in {time.perf_counter() - start:.0f}s -> {model_path}")

    def make_env() -> gym.Env:
        return SkillWrapper(Monitor(gym.make(args.env)), model_path, level=args.level)

    env = make_env()
    agent = SAC("MlpPolicy", env, **skill_agent_kwargs(env, "SAC"), seed=args.seed, device="cpu", verbose=0)
    budget = PrimitiveStepBudget(args.budget)
    start = time.perf_counter()
    agent.learn(total_timesteps=args.budget, callback=budget)
    returns, _ = evaluate_task(agent, make_env(), args.eval_episodes, seed=10_000 + args.seed)
    ret = float(np.mean(returns))
    print(f"SAC over level-{args.level} skills on {args.env}: {budget.primitive_steps:,} primitive steps in "
          f"{time.perf_counter() - start:.0f}s; greedy return over {args.eval_episodes} episodes {ret:.1f}")
    agent.save(out / "sac_skills.zip")
    return {"return": ret}


if __name__ == "__main__":
    main()
