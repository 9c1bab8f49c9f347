"""What downstream_ppo.py and downstream_sac.py share: arguments, the skill model, the env, the report.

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
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.monitor import Monitor

from sb3_hlsl import HLSL, SkillWrapper, recommended_skill_steps
from sb3_hlsl.envs.tasks import HOLD_TASK_ID
from sb3_hlsl.evaluation.downstream import evaluate_task
from sb3_hlsl.hyperparams import learn_timesteps
from sb3_hlsl.wrappers import PrimitiveStepBudget


def parse_args(doc: str, argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=None, help="HLSL zip (default: train a quick one first)")
    parser.add_argument("--task", default=HOLD_TASK_ID,
                        help="task env id (CartPole-mod-hold / -hold-sparse / -travel / -speed)")
    parser.add_argument("--level", type=int, default=1,
                        help="skill level the agent chooses (1..3; 1 is the recommended one on hold)")
    parser.add_argument("--budget", type=int, default=20_000, help="training budget in PRIMITIVE env steps")
    parser.add_argument("--skill-steps", type=int, default=None,
                        help="primitive steps per decision (default: recommended_skill_steps(algo, level): "
                             "3 for PPO at level 1, 7 for SAC at level 2 on a shaped task, else the level's horizon)")
    parser.add_argument("--n-envs", type=int, default=8, help="parallel envs (PPO; its settings were tuned with 8)")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="folder for the agent zip (default: a temporary folder)")
    return parser.parse_args(argv)


def quick_model(out: pathlib.Path, seed: int) -> str:
    """Train the 'quick' schedule (every level once, a few seconds) and save it: a stand-in skill model."""
    print("no --model given: training a quick HLSL model first (its skills are crude; see train_skills.py)")
    model = HLSL("CartPole-mod", schedule="quick", seed=seed).learn()
    path = out / "quick_hlsl.zip"
    model.save(path)
    return str(path)


def run(
    name: str, doc: str, argv: list[str] | None, make_agent: Callable[[argparse.Namespace, Callable[[], gym.Env]], Any]
) -> dict[str, float]:
    """Parse arguments, build the skill env, train ``make_agent(args, make_env)`` to the budget, report."""
    args = parse_args(doc, argv)
    torch.set_num_threads(1)
    out = pathlib.Path(args.out or tempfile.mkdtemp(prefix=f"downstream_{name.lower()}_"))
    out.mkdir(parents=True, exist_ok=True)
    model_path = args.model or quick_model(out, args.seed)
    try:  # the task envs say whether they reward only at a goal
        sparse = bool(gym.make(args.task).get_wrapper_attr("sparse"))
    except AttributeError:
        sparse = False
    interval = args.skill_steps if args.skill_steps is not None else recommended_skill_steps(name, args.level, sparse)

    def make_env() -> gym.Env:
        return SkillWrapper(Monitor(gym.make(args.task)), model_path, level=args.level, skill_steps=interval)

    agent = make_agent(args, make_env)
    skill_steps = make_env().skill_steps  # type: ignore[attr-defined]
    budget = PrimitiveStepBudget(args.budget)
    start = time.perf_counter()
    # total_timesteps counts decisions: PPO's schedules need the budget's decisions; SAC runs until the
    # primitive budget, which the callback enforces
    agent.learn(total_timesteps=learn_timesteps(agent, args.budget, skill_steps), callback=budget)
    wall = time.perf_counter() - start
    agent.save(out / f"{name.lower()}_skills.zip")
    returns, successes = evaluate_task(agent, make_env(), args.eval_episodes, seed=10_000 + args.seed)
    ret, success = float(np.mean(returns)), float(np.mean(successes))
    curve = budget.episodes
    fifth = max(len(curve) // 5, 1)
    first = np.mean([r for _, r, _ in curve[:fifth]]) if curve else float("nan")
    last = np.mean([r for _, r, _ in curve[-fifth:]]) if curve else float("nan")
    print(f"{name} on level-{args.level} skills ({skill_steps} primitive steps each) on {args.task}: "
          f"{budget.primitive_steps:,} primitive steps ({agent.num_timesteps:,} skill choices) in {wall:.1f}s")
    print(f"  training episodes: {len(curve)}, return first 20% {first:.3f} -> last 20% {last:.3f}")
    print(f"  greedy evaluation over {args.eval_episodes} episodes: return {ret:.3f}, success rate {success:.0%}")
    print(f"  agent saved to {out / f'{name.lower()}_skills.zip'}")
    return {"return": ret, "success": success}
