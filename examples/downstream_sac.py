"""SAC on learned skills: the off-policy counterpart of downstream_ppo.py.

Usage::

    python examples/downstream_sac.py                                  # trains a quick model first (~5 s)
    python examples/downstream_sac.py --model runs/skills/hlsl.zip --level 3 --budget 200000

The env stack is ``SkillWrapper(Monitor(gym.make(task)), model, level)``: Monitor sits INSIDE so
episode returns and lengths are the task's, in primitive steps, and the training budget is counted
in primitive steps too (:class:`~sb3_hlsl.wrappers.PrimitiveStepBudget`), so the numbers compare
with flat PPO on the same task at the same budget. The model is passed to the envs as a path, the
form that also works in ``SubprocVecEnv`` workers and rl-zoo configs.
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

from sb3_hlsl import HLSL, SkillWrapper
from sb3_hlsl.envs.tasks import TRAVEL_TASK_ID
from sb3_hlsl.wrappers import PrimitiveStepBudget


def quick_model(out: pathlib.Path, seed: int) -> str:
    """Train the 'quick' schedule (every level once, a few seconds) and save it: a stand-in skill model."""
    print("no --model given: training a quick HLSL model first (its skills are crude; see train_skills.py)")
    model = HLSL("CartPole-mod", schedule="quick", seed=seed).learn()
    path = out / "quick_hlsl.zip"
    model.save(path)
    return str(path)


def evaluate(agent, env: gym.Env, n_episodes: int, seed: int) -> tuple[float, float]:
    """Mean task return (the inner Monitor's, in primitive steps) and success rate of the greedy agent."""
    returns, successes = [], []
    for k in range(n_episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        while not done:
            action, _ = agent.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        returns.append(info["episode"]["r"])
        successes.append(bool(info.get("is_success", False)))
    return float(np.mean(returns)), float(np.mean(successes))


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=None, help="HLSL zip (default: train a quick one first)")
    parser.add_argument("--task", default=TRAVEL_TASK_ID, help="task env id (CartPole-mod-travel / -speed)")
    parser.add_argument("--level", type=int, default=2, help="skill level the agent chooses (1..3)")
    parser.add_argument("--budget", type=int, default=20_000, help="training budget in PRIMITIVE env steps")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="folder for the agent zip (default: a temporary folder)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    out = pathlib.Path(args.out or tempfile.mkdtemp(prefix="downstream_sac_"))
    out.mkdir(parents=True, exist_ok=True)
    model_path = args.model or quick_model(out, args.seed)

    def make_env() -> gym.Env:
        return SkillWrapper(Monitor(gym.make(args.task)), model_path, level=args.level)

    env = make_env()
    skill_steps = env.skill_steps
    # One agent step is a whole skill: discount per skill (0.99 per 7 primitive steps); start
    # learning after a few dozen skills, one gradient step per skill.
    agent = SAC(
        "MlpPolicy", env, learning_starts=50, batch_size=64, buffer_size=100_000, train_freq=1, gradient_steps=1,
        gamma=0.99 ** (skill_steps / 7), learning_rate=1e-3, seed=args.seed, device="cpu", verbose=0,
    )
    budget = PrimitiveStepBudget(args.budget)
    start = time.perf_counter()
    agent.learn(total_timesteps=args.budget, callback=budget)  # the callback stops it at the primitive budget
    wall = time.perf_counter() - start
    agent.save(out / "sac_skills.zip")
    ret, success = evaluate(agent, make_env(), args.eval_episodes, seed=10_000 + args.seed)
    curve = budget.episodes
    first = np.mean([r for _, r, _ in curve[: max(len(curve) // 5, 1)]]) if curve else float("nan")
    last = np.mean([r for _, r, _ in curve[-max(len(curve) // 5, 1) :]]) if curve else float("nan")
    print(f"SAC on level-{args.level} skills ({skill_steps} primitive steps each) on {args.task}: "
          f"{budget.primitive_steps:,} primitive steps ({agent.num_timesteps:,} skill choices) in {wall:.1f}s")
    print(f"  training episodes: {len(curve)}, return first 20% {first:.3f} -> last 20% {last:.3f}")
    print(f"  greedy evaluation over {args.eval_episodes} episodes: return {ret:.3f}, success rate {success:.0%}")
    print(f"  agent saved to {out / 'sac_skills.zip'}")
    return {"return": ret, "success": success}


if __name__ == "__main__":
    main()
