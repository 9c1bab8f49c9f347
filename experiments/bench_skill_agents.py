"""PPO / SAC over SkillWrapper (or flat PPO / DQN) on a task, with budget curves, over models and agent seeds.

Every run trains one agent to ``--budget`` PRIMITIVE env steps (``PrimitiveStepBudget``) and
evaluates it greedily (``evaluate_task``, ``--eval-episodes`` episodes with fixed reset seeds) each
time its primitive-step count passes a point of ``--curve`` and at the end: one run gives the
whole budget curve (return against primitive steps). Agent settings are
``sb3_hlsl.skill_agent_kwargs(env, algo, n_envs)`` (the project's recommendation) updated with
``--set key=value`` (values parsed as Python literals), so a tuning result is re-run as::

    python experiments/bench_skill_agents.py --models runs/sweep/seed_*/model.zip --algo SAC --levels 1 \\
        --task CartPole-mod-hold --seeds 5 --jobs 2 --out experiments/results/skill_agents/sac_l1_hold

``--levels 0`` is the flat agent on primitive actions (Discrete(2)), with SB3's defaults unless
``--set`` says otherwise (PPO or DQN). ``--decision-steps`` overrides the wrapper's skill_steps,
``--latent-scale`` its latent scale. Writes ``<out>/runs.json`` (rewritten after every run) and
prints a table: mean final return per (model, level) with a 95% bootstrap interval over agent
seeds, its share of the LQR controller's return where the task has one, and the skill planner's
return over the same level and decision interval (what the level can express; 3 episodes).
"""

from __future__ import annotations

import argparse
import ast
import concurrent.futures as cf
import json
import multiprocessing as mp
import os
import pathlib
import sys
import time
from typing import Any

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_downstream import bootstrap_ci, machine

CONTROLLER_TARGETS = {"CartPole-mod-hold": 3.0, "CartPole-mod-travel": 10.0, "CartPole-mod-hold-sparse": 3.0}
DEFAULT_CURVE = (25_000, 50_000, 100_000, 200_000, 500_000, 1_000_000)


def parse_sets(pairs: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep:
            raise SystemExit(f"--set takes key=value, got {pair!r}")
        try:
            out[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            out[key] = text
    return out


def agent_kwargs(env: Any, algo: str, level: int, n_envs: int, overrides: dict[str, Any]) -> dict[str, Any]:
    """The recommended kwargs (skill agents) or SB3's defaults (flat), then the overrides.

    ``gamma_step`` and ``primitive_steps_per_rollout`` in the overrides go to ``skill_agent_kwargs``;
    ``log_std_init`` and ``net_arch`` into ``policy_kwargs``.
    """
    from sb3_hlsl import skill_agent_kwargs

    extra = dict(overrides)
    rule = {k: extra.pop(k) for k in ("gamma_step", "primitive_steps_per_rollout") if k in extra}
    kwargs = skill_agent_kwargs(env, algo, n_envs=n_envs, **rule) if level > 0 else {}
    policy_kwargs = dict(kwargs.pop("policy_kwargs", {}))
    for key in ("log_std_init", "net_arch"):
        if key in extra:
            policy_kwargs[key] = extra.pop(key)
    kwargs.update(extra)
    if policy_kwargs:
        kwargs["policy_kwargs"] = policy_kwargs
    return kwargs


def make_env(task: str, task_kwargs: dict[str, Any], model: Any, level: int, decision_steps: int | None,
             latent_scale: float | None) -> Any:
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor

    from sb3_hlsl import SkillWrapper

    env = Monitor(gym.make(task, **task_kwargs))
    if level == 0:
        return env
    extra = {} if latent_scale is None else {"latent_scale": latent_scale}
    return SkillWrapper(env, model, level=level, skill_steps=decision_steps, **extra)


def linear_schedules(kwargs: dict[str, Any]) -> dict[str, Any]:
    """rl-zoo3's ``lin_<x>`` values (``--set learning_rate=lin_1e-3``) as SB3's ``LinearSchedule(x, 0, 1)``."""
    from stable_baselines3.common.utils import LinearSchedule

    return {key: LinearSchedule(float(value[4:]), 0.0, 1.0) if isinstance(value, str) and value.startswith("lin_")
            else value for key, value in kwargs.items()}


class NormalizedPredictor:
    """An agent trained under ``VecNormalize``, acting on raw observations (``--set normalize=True``)."""

    def __init__(self, agent: Any, vec_normalize: Any) -> None:
        self.agent, self.vec_normalize = agent, vec_normalize

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> Any:
        obs = self.vec_normalize.normalize_obs(observation)
        return self.agent.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)


def run_one(job: dict[str, Any]) -> dict[str, Any]:
    """Train and evaluate one agent (a worker process; one torch thread)."""
    import torch

    torch.set_num_threads(1)
    from stable_baselines3 import DQN, PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    import sb3_hlsl  # noqa: F401  (registers the tasks)
    from sb3_hlsl import HLSL
    from sb3_hlsl.evaluation.downstream import evaluate_task
    from sb3_hlsl.hyperparams import learn_timesteps
    from sb3_hlsl.wrappers import PrimitiveStepBudget

    level, algo = job["level"], job["algo"]
    model = HLSL.load(job["model"], device="cpu") if level > 0 else None
    n_envs = int(job["overrides"].get("n_envs", 1))
    normalize = job["overrides"].get("normalize", False)  # True, "obs" or "reward": what VecNormalize scales
    if normalize not in (False, True, "obs", "reward"):
        raise SystemExit(f"normalize must be True, False, obs or reward, got {normalize!r}")
    overrides = {k: v for k, v in job["overrides"].items() if k not in ("n_envs", "normalize")}

    def env_fn() -> Any:
        return make_env(job["task"], job["task_kwargs"], model, level, job["decision_steps"], job["latent_scale"])

    vec = DummyVecEnv([env_fn for _ in range(n_envs)])
    kwargs = agent_kwargs(vec.envs[0] if level > 0 else 1, algo, level, n_envs, overrides)
    cls = {"PPO": PPO, "SAC": SAC, "DQN": DQN}[algo]
    train_env = VecNormalize(vec, norm_obs=normalize in (True, "obs"), norm_reward=normalize in (True, "reward"),
                             gamma=kwargs.get("gamma", 0.99)) if normalize else vec
    budget_cb = PrimitiveStepBudget(job["budget"])
    kwargs = linear_schedules(kwargs)
    agent = cls("MlpPolicy", train_env, seed=job["seed"], device="cpu", verbose=0, **kwargs)
    eval_env = env_fn()
    # with VecNormalize the policy reads normalised observations: evaluate it through the
    # training statistics (frozen at the moment of evaluation), as rl-zoo3 does
    player = NormalizedPredictor(agent, train_env) if normalize else agent
    eval_seed = 1_000_000 + 1000 * job["seed"]
    curve: list[dict[str, Any]] = []

    class Curve(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.points = [p for p in job["curve"] if p < job["budget"]]

        def _on_step(self) -> bool:
            if self.points and budget_cb.primitive_steps >= self.points[0]:
                point = self.points.pop(0)
                returns, successes = evaluate_task(player, eval_env, job["eval_episodes"], seed=eval_seed)
                curve.append({"budget": point, "primitive_steps": budget_cb.primitive_steps,
                              "return": float(np.mean(returns)), "success": float(np.mean(successes))})
            return True

    start = time.perf_counter()
    skill_steps = vec.envs[0].skill_steps if level > 0 else 1
    total_timesteps = learn_timesteps(kwargs, job["budget"], skill_steps)
    agent.learn(total_timesteps=total_timesteps, callback=[budget_cb, Curve()])
    seconds = time.perf_counter() - start
    returns, successes = evaluate_task(player, eval_env, job["eval_episodes"], seed=eval_seed)
    curve.append({"budget": job["budget"], "primitive_steps": budget_cb.primitive_steps,
                  "return": float(np.mean(returns)), "success": float(np.mean(successes))})
    printable = {k: (v if isinstance(v, int | float | str | bool | list | dict) or v is None else repr(v))
                 for k, v in kwargs.items()}
    return {**job, "kwargs": printable, "eval_returns": returns, "eval_successes": successes,
            "eval_return": float(np.mean(returns)), "eval_success": float(np.mean(successes)),
            "curve": curve, "train_seconds": round(seconds, 1), "agent_steps": int(agent.num_timesteps),
            "learn_total_timesteps": total_timesteps}


def controller_return(task: str, task_kwargs: dict[str, Any], episodes: int) -> float | None:
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor

    import sb3_hlsl  # noqa: F401
    from sb3_hlsl.envs.controllers import LQRController
    from sb3_hlsl.evaluation.downstream import evaluate_task

    if task not in CONTROLLER_TARGETS:
        return None
    target = float(task_kwargs.get("target_x", CONTROLLER_TARGETS[task]))
    returns, _ = evaluate_task(LQRController(target), Monitor(gym.make(task, **task_kwargs)), episodes,
                               seed=1_000_000)
    return float(np.mean(returns))


def planner_return(task: str, task_kwargs: dict[str, Any], model: str, level: int, decision_steps: int | None,
                   episodes: int) -> float | None:
    """The skill planner's return over the same level and interval on the same task (None for other tasks)."""
    from sb3_hlsl import HLSL
    from sb3_hlsl.planning import SkillPlanner, hold_task, travel_task

    if level == 0:
        return None
    builders = {"CartPole-mod-hold": lambda: hold_task(**task_kwargs),
                "CartPole-mod-hold-sparse": lambda: hold_task(sparse=True, **task_kwargs),
                "CartPole-mod-travel": lambda: travel_task(**task_kwargs)}
    if task not in builders:
        return None
    planner = SkillPlanner.for_level(HLSL.load(model, device="cpu"), level, builders[task](), steps=decision_steps)
    return planner.evaluate(episodes, 1_000_000).mean_return


def table(runs: list[dict[str, Any]], ceiling: float | None, planners: dict[str, float | None]) -> str:
    lines = ["| model | level | seeds | final return [95% CI] | share of controller | success [95% CI] | planner "
             "| s/run |",
             "|---|---|---|---|---|---|---|---|"]
    keys = sorted({(r["model"], r["level"]) for r in runs})
    for model, level in keys:
        mine = [r for r in runs if r["model"] == model and r["level"] == level]
        mean, lo, hi = bootstrap_ci([r["eval_return"] for r in mine])
        share = f"{mean / ceiling:.0%}" if ceiling else "-"
        success, s_lo, s_hi = bootstrap_ci([r["eval_success"] for r in mine])
        secs = np.mean([r["train_seconds"] for r in mine])
        path = pathlib.Path(model)
        name = "flat" if level == 0 else (path.parent.name if path.name == "model.zip" else path.stem)
        plan = planners.get(f"{model}|{level}")
        lines.append(f"| {name} | {level} | {len(mine)} | {mean:.0f} [{lo:.0f}, {hi:.0f}] | {share} | "
                     f"{success:.2f} [{s_lo:.2f}, {s_hi:.2f}] | {'-' if plan is None else f'{plan:.0f}'} | "
                     f"{secs:.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", default=["-"], help="HLSL model zips (ignored for --levels 0)")
    parser.add_argument("--algo", choices=("PPO", "SAC", "DQN"), default="SAC")
    parser.add_argument("--levels", nargs="+", type=int, default=[1])
    parser.add_argument("--task", default="CartPole-mod-hold")
    parser.add_argument("--task-kwargs", default="{}", help="a Python dict literal for gym.make(task, ...)")
    parser.add_argument("--budget", type=int, default=200_000)
    parser.add_argument("--curve", nargs="*", type=int, default=list(DEFAULT_CURVE))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--decision-steps", type=int, default=None)
    parser.add_argument("--latent-scale", type=float, default=None)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--from-json", nargs="+", default=None, metavar="RUNS_JSON",
                        help="only print the table of finished runs (several runs.json files are merged)")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.from_json:
        saved = [json.loads(pathlib.Path(p).read_text()) for p in args.from_json]
        merged = [r for d in saved for r in d["runs"]]
        first = merged[0]
        planners = {f"{m}|{lv}": planner_return(first["task"], first["task_kwargs"], m, lv, first["decision_steps"], 3)
                    for m, lv in sorted({(r["model"], r["level"]) for r in merged})}
        text = table(merged, saved[0]["config"]["controller_return"], planners)
        print(text)
        commands = "\n".join(f"`{d['config']['command']}`" for d in saved)
        (out / "table.md").write_text(f"{commands}\n\n{saved[0]['config']['machine']}\n\n{text}\n")
        return
    task_kwargs = ast.literal_eval(args.task_kwargs)
    overrides = parse_sets(args.set)
    jobs = []
    for level in args.levels:
        for model in (args.models if level > 0 else ["-"]):
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                jobs.append({"model": model, "level": level, "seed": seed, "algo": args.algo, "task": args.task,
                             "task_kwargs": task_kwargs, "budget": args.budget, "curve": args.curve,
                             "eval_episodes": args.eval_episodes, "decision_steps": args.decision_steps,
                             "latent_scale": args.latent_scale, "overrides": overrides})
    ceiling = controller_return(args.task, task_kwargs, args.eval_episodes)
    planners = {f"{m}|{lv}": planner_return(args.task, task_kwargs, m, lv, args.decision_steps, 3)
                for lv in args.levels for m in (args.models if lv > 0 else ["-"])}
    config = {"command": " ".join(["python", *sys.argv]), "machine": machine(), "controller_return": ceiling,
              "planner_returns": planners, "jobs": len(jobs)}
    print(f"{len(jobs)} runs; controller {ceiling}; planner {planners}", flush=True)
    runs: list[dict[str, Any]] = []
    start = time.perf_counter()

    def record(run: dict[str, Any]) -> None:
        runs.append(run)
        print(f"[{len(runs)}/{len(jobs)}] {run['model']} L{run['level']} seed {run['seed']}: "
              f"return {run['eval_return']:.1f} success {run['eval_success']:.2f} "
              f"curve {[round(c['return']) for c in run['curve']]} | {run['train_seconds']:.0f}s "
              f"| elapsed {time.perf_counter() - start:.0f}s", flush=True)
        (out / "runs.json").write_text(json.dumps({"config": config, "runs": runs}, indent=1))

    if args.jobs <= 1:
        for job in jobs:
            record(run_one(job))
    else:
        with cf.ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")) as pool:
            for fut in cf.as_completed([pool.submit(run_one, job) for job in jobs]):
                record(fut.result())
    text = table(runs, ceiling, planners)
    print(text)
    (out / "table.md").write_text(f"`{config['command']}`\n\n{config['machine']}\n\n{text}\n")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
