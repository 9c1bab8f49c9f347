"""Downstream RL on learned skills vs flat RL, at equal PRIMITIVE env-step budgets.

For each task (``CartPole-mod-travel``, ``CartPole-mod-speed``, ``CartPole-mod-hold``) and seed, trains PPO
agents that act

- ``flat``: on the primitive actions (Discrete(2));
- ``repeat4``: on primitive actions held for 4 steps (a no-learning temporal abstraction);
- ``skills-L1``/``-L2``/``-L3``: on a trained HLSL model's level-1/2/3 skills through
  :class:`~sb3_hlsl.SkillWrapper` (7, 49, 490 primitive steps per choice);
- ``untrained-L2``/``-L3``: the same wrapper over an UNTRAINED HLSL model (constructed, never
  learned, one per seed): separates "skills help" from "any commitment over 49/490 steps helps";
- ``controller``: no learning: the hand-written LQR controller (:mod:`sb3_hlsl.envs.controllers`), the
  ceiling, on the tasks it is defined for (hold: go to 3 m; travel: go to 10 m; none for speed);

then evaluates each final agent greedily on ``--eval-episodes`` fresh episodes. Every env is
``<agent wrapper>(Monitor(gym.make(task)))``: Monitor is inside, so returns and lengths are the
task's in primitive steps, and the budget is enforced in primitive steps by
:class:`~sb3_hlsl.wrappers.PrimitiveStepBudget` (PPO's ``num_timesteps`` counts wrapper steps).

PPO hyper-parameters (one rule for all agents; N = primitive steps per agent step: 1, 4, 7, 49, 490):

- ``gamma = 0.99 ** (N / 7)``: the same discount per primitive step for every agent
  (0.99857/step, a ~700-step horizon, which a 10 m travel in a 1000-step episode needs); level 1
  gets the usual 0.99, level 3 0.49 per skill (episodes are only ~2-3 skills long);
- ``gae_lambda = 0.95``; ``n_epochs = 10``; ``ent_coef = 0``; 4 envs (DummyVecEnv);
- rollout = ~2048 primitive steps: ``n_steps = max(8, 2048 // (4 N))`` per env, so every agent
  gets about the same number of updates per primitive step; the floor of 32 transitions per
  update rules at levels 2 and 3 (there are only ~400 level-3 decisions in 200k steps);
- ``batch_size = min(64, transitions per update // 2)``; learning rate 3e-4 for N <= 7
  (SB3's default) and 1e-3 for the coarse levels, which get 10-100x fewer gradient steps.

Usage::

    python experiments/bench_downstream.py --budget 20000 --seeds 2            # smoke run, a few minutes
    python experiments/bench_downstream.py --model runs/bench_model/hlsl.zip --jobs 2   # the real thing

Writes ``<out>/downstream.json`` (every run, its learning curve and the summary; rewritten after
each run, so a long run can be inspected) and ``<out>/downstream_curves.png``, and prints a table
of the mean final return and success rate with 95% bootstrap intervals over seeds.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing as mp
import os
import pathlib
import platform
import sys
import time
import warnings
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

#: every agent the benchmark knows; ``--agents`` picks a subset
AGENTS = ("flat", "repeat4", "skills-L1", "skills-L2", "skills-L3", "untrained-L2", "untrained-L3", "controller")
TASKS = ("CartPole-mod-travel", "CartPole-mod-speed", "CartPole-mod-hold")
#: the hand-written controller's goal position per task (tasks without one get no controller run)
CONTROLLER_TARGETS = {"CartPole-mod-travel": 10.0, "CartPole-mod-hold": 3.0}
N_ENVS = 4


class ActionRepeat(gym.Wrapper):
    """Hold each primitive action for ``repeat`` steps (sum rewards, stop early on episode end).

    Reports ``info["skill_steps"]`` like :class:`~sb3_hlsl.SkillWrapper`, so the same budget
    callback counts its primitive steps.
    """

    def __init__(self, env: gym.Env, repeat: int) -> None:
        super().__init__(env)
        self.repeat = int(repeat)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        total, k = 0.0, 0
        while k < self.repeat:
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            k += 1
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, {**info, "skill_steps": k}


def agent_steps(agent: str) -> tuple[str, int | None]:
    """(kind, level) of an agent name: ('flat', None), ('repeat', None), ('skills', 2), ('untrained', 3)."""
    if agent == "flat":
        return "flat", None
    if agent == "repeat4":
        return "repeat", None
    if agent == "controller":
        return "controller", None
    kind, level = agent.split("-L")
    return kind, int(level)


def ppo_hyperparameters(n: int) -> dict[str, Any]:
    """The rule in the module docstring, for N = ``n`` primitive steps per agent step."""
    n_steps = max(8, 2048 // (N_ENVS * n))
    return {
        "n_steps": n_steps,
        "batch_size": min(64, n_steps * N_ENVS // 2),
        "gamma": 0.99 ** (n / 7),
        "gae_lambda": 0.95,
        "n_epochs": 10,
        "learning_rate": 3e-4 if n <= 7 else 1e-3,
    }


def make_env(task: str, agent: str, model: Any) -> gym.Env:
    """``<agent wrapper>(Monitor(gym.make(task)))``; ``model`` is a path or an HLSL instance (skill agents)."""
    from stable_baselines3.common.monitor import Monitor

    from sb3_hlsl import SkillWrapper

    env: gym.Env = Monitor(gym.make(task))
    kind, level = agent_steps(agent)
    if kind == "repeat":
        return ActionRepeat(env, 4)
    if kind in ("skills", "untrained"):
        return SkillWrapper(env, model, level=level)
    return env


def run_one(task: str, agent: str, seed: int, budget: int, model_path: str, eval_episodes: int) -> dict[str, Any]:
    """Train one PPO agent to ``budget`` primitive steps and evaluate it (runs in a worker process)."""
    import torch

    torch.set_num_threads(1)
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    import sb3_hlsl  # noqa: F401  (registers the tasks)
    from sb3_hlsl import HLSL
    from sb3_hlsl.evaluation.downstream import evaluate_task
    from sb3_hlsl.wrappers import PrimitiveStepBudget

    kind, _ = agent_steps(agent)
    if kind == "controller":
        from sb3_hlsl.envs.controllers import LQRController

        returns, successes = evaluate_task(LQRController(CONTROLLER_TARGETS[task]), make_env(task, agent, None),
                                           eval_episodes, seed=1_000_000 + 1000 * seed)
        return {
            "task": task, "agent": agent, "seed": seed, "budget": 0, "primitive_steps_per_action": 1,
            "hyperparameters": {}, "primitive_steps": 0, "agent_steps": 0, "train_seconds": 0.0,
            "eval_returns": returns, "eval_successes": successes, "eval_return": float(np.mean(returns)),
            "eval_success": float(np.mean(successes)), "n_episodes": 0, "curve": None,
        }
    model: Any = None
    if kind == "skills":
        model = HLSL.load(model_path, device="cpu")
    elif kind == "untrained":
        trained = HLSL.load(model_path, device="cpu")  # same architecture, fresh random weights
        model = HLSL("CartPole-mod", **trained.hierarchy_kwargs, seed=seed)
    start = time.perf_counter()
    vec = DummyVecEnv([lambda: make_env(task, agent, model) for _ in range(N_ENVS)])
    n = int(getattr(vec.envs[0], "skill_steps", getattr(vec.envs[0], "repeat", 1)))
    hp = ppo_hyperparameters(n)
    ppo = PPO("MlpPolicy", vec, seed=seed, device="cpu", verbose=0, **hp)
    callback = PrimitiveStepBudget(budget)
    ppo.learn(total_timesteps=budget, callback=callback)  # stopped by the callback at `budget` primitive steps
    train_s = time.perf_counter() - start
    returns, successes = evaluate_task(ppo, make_env(task, agent, model), eval_episodes, seed=1_000_000 + 1000 * seed)
    return {
        "task": task, "agent": agent, "seed": seed, "budget": budget, "primitive_steps_per_action": n,
        "hyperparameters": hp, "primitive_steps": callback.primitive_steps, "agent_steps": int(ppo.num_timesteps),
        "train_seconds": round(train_s, 1), "eval_returns": returns, "eval_successes": successes,
        "eval_return": float(np.mean(returns)), "eval_success": float(np.mean(successes)),
        "n_episodes": len(callback.episodes), "curve": binned_curve(callback.episodes, budget),
    }


def bootstrap_ci(values: list[float], n_boot: int = 10_000, seed: int = 0) -> tuple[float, float, float]:
    """Mean and 95% percentile-bootstrap interval of the mean (over seeds)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = rng.choice(x, size=(n_boot, x.size), replace=True).mean(axis=1)
    return float(x.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def summarise(runs: list[dict[str, Any]], tasks: list[str], agents: list[str]) -> list[dict[str, Any]]:
    rows = []
    for task in tasks:
        for agent in agents:
            mine = [r for r in runs if r["task"] == task and r["agent"] == agent]
            if not mine:
                continue
            ret = bootstrap_ci([r["eval_return"] for r in mine])
            suc = bootstrap_ci([r["eval_success"] for r in mine])
            rows.append({
                "task": task, "agent": agent, "n_seeds": len(mine),
                "return_mean": ret[0], "return_ci": [ret[1], ret[2]],
                "success_mean": suc[0], "success_ci": [suc[1], suc[2]],
                "train_seconds_mean": float(np.mean([r["train_seconds"] for r in mine])),
            })
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| task | agent | seeds | final return (95% CI) | success rate (95% CI) | train s/run |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['agent']} | {r['n_seeds']} | {r['return_mean']:.3g} "
            f"[{r['return_ci'][0]:.3g}, {r['return_ci'][1]:.3g}] | {r['success_mean']:.2f} "
            f"[{r['success_ci'][0]:.2f}, {r['success_ci'][1]:.2f}] | {r['train_seconds_mean']:.0f} |"
        )
    return "\n".join(lines)


def against_controller(rows: list[dict[str, Any]]) -> list[str]:
    """One line per task with a controller run: each learning agent's mean return as a share of the ceiling."""
    lines = []
    for task in dict.fromkeys(r["task"] for r in rows):
        ceiling = next((r["return_mean"] for r in rows if r["task"] == task and r["agent"] == "controller"), None)
        if not ceiling:
            continue
        shares = [f"{r['agent']} {r['return_mean'] / ceiling:.1%}" for r in rows
                  if r["task"] == task and r["agent"] != "controller"]
        lines.append(f"{task}: share of the controller's return ({ceiling:.3g}): " + ", ".join(shares))
    return lines


def binned_curve(episodes: list[tuple[int, float, bool | None]], budget: int, n_bins: int = 40) -> dict[str, list]:
    """Training episodes -> mean return / success per primitive-step bin (None where no episode ended).

    Raw episode lists are 10^3-10^4 entries per run (an agent that drops the pole at once has
    ~12 000 episodes in 200k steps), so the JSON keeps only these bins.
    """
    ret: list[float | None] = [None] * n_bins
    suc: list[float | None] = [None] * n_bins
    count = [0] * n_bins
    if episodes:
        steps = np.array([e[0] for e in episodes], dtype=np.float64)
        rets = np.array([e[1] for e in episodes], dtype=np.float64)
        oks = np.array([bool(e[2]) for e in episodes], dtype=np.float64)
        idx = np.minimum((steps / budget * n_bins).astype(int), n_bins - 1)
        for b in range(n_bins):
            sel = idx == b
            count[b] = int(sel.sum())
            if count[b]:
                ret[b], suc[b] = round(float(rets[sel].mean()), 4), round(float(oks[sel].mean()), 4)
    centres = [round((b + 0.5) * budget / n_bins) for b in range(n_bins)]
    return {"steps": centres, "return": ret, "success": suc, "episodes": count}


def plot_curves(runs: list[dict[str, Any]], tasks: list[str], agents: list[str], path: pathlib.Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        warnings.warn("matplotlib is not installed: no learning-curve plot", stacklevel=2)
        return False
    fig, axes = plt.subplots(1, len(tasks), figsize=(6.5 * len(tasks), 4.5), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for agent in agents:
            mine = [r for r in runs if r["task"] == task and r["agent"] == agent]
            if not mine:
                continue
            if mine[0]["curve"] is None:  # the controller learns nothing: its evaluation as a line
                ax.axhline(float(np.mean([r["eval_return"] for r in mine])), color="k", ls="--", lw=1,
                           label=f"{agent} (evaluation)")
                continue
            x = np.asarray(mine[0]["curve"]["steps"], dtype=np.float64)
            curves = np.array([[np.nan if v is None else v for v in r["curve"]["return"]] for r in mine])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN bins
                mean = np.nanmean(curves, axis=0)
                lo, hi = np.nanmin(curves, axis=0), np.nanmax(curves, axis=0)
            (line,) = ax.plot(x, mean, label=f"{agent} (n={len(mine)})")
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.15)
        ax.set_title(task)
        ax.set_xlabel("primitive env steps")
        ax.set_ylabel("training episode return (mean over seeds; band: min-max)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}, " \
           f"Python {platform.python_version()}"


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--budget", type=int, default=200_000, help="primitive env steps per agent")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--agents", nargs="+", default=list(AGENTS), choices=AGENTS)
    parser.add_argument("--model", default=None, help="trained HLSL zip (default: train a quick one; numbers then "
                                                      "say little about real skills)")
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (each uses one torch thread)")
    parser.add_argument("--out", default="experiments/results/downstream")
    parser.add_argument("--from-json", default=None, help="only re-print the table and re-draw the plot of a "
                                                          "finished run's downstream.json (into --out)")
    args = parser.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.from_json is not None:
        saved = json.loads(pathlib.Path(args.from_json).read_text())
        cfg = saved["config"]
        summary = summarise(saved["runs"], cfg["tasks"], cfg["agents"])
        print(f"{cfg['command']}\n{cfg['machine']}\n{format_table(summary)}")
        for line in against_controller(summary):
            print(line)
        plot_curves(saved["runs"], cfg["tasks"], cfg["agents"], out / "downstream_curves.png")
        return summary
    model_path = args.model
    if model_path is None:
        import torch

        from sb3_hlsl import HLSL

        torch.set_num_threads(1)
        print("no --model: training a quick-schedule HLSL model (crude skills: a smoke test, not a result)")
        model_path = str(out / "quick_hlsl.zip")
        HLSL("CartPole-mod", schedule="quick", seed=0).learn().save(model_path)

    jobs = [(t, a, s) for t in args.tasks for s in range(args.seeds) for a in args.agents
            if a != "controller" or t in CONTROLLER_TARGETS]
    config = {
        "budget": args.budget, "seeds": args.seeds, "tasks": args.tasks, "agents": args.agents,
        "model": model_path, "eval_episodes": args.eval_episodes, "jobs": args.jobs, "n_envs": N_ENVS,
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]), "machine": machine(),
    }
    print(f"{len(jobs)} runs ({len(args.tasks)} tasks x {len(args.agents)} agents x {args.seeds} seeds), "
          f"{args.budget:,} primitive steps each, {args.jobs} worker(s); model {model_path}", flush=True)
    runs: list[dict[str, Any]] = []
    start = time.perf_counter()

    def record(run: dict[str, Any]) -> None:
        runs.append(run)
        print(f"[{len(runs):3d}/{len(jobs)}] {run['task']:20s} {run['agent']:13s} seed {run['seed']} | "
              f"return {run['eval_return']:8.3f} success {run['eval_success']:.2f} | "
              f"{run['primitive_steps']:,} prim / {run['agent_steps']:,} agent steps | {run['train_seconds']:.0f}s "
              f"| elapsed {time.perf_counter() - start:.0f}s", flush=True)
        summary = summarise(runs, args.tasks, args.agents)
        (out / "downstream.json").write_text(json.dumps({"config": config, "summary": summary, "runs": runs}))

    call = [(t, a, s, args.budget, model_path, args.eval_episodes) for t, a, s in jobs]
    if args.jobs <= 1:
        for c in call:
            record(run_one(*c))
    else:
        with cf.ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")) as pool:
            for fut in cf.as_completed([pool.submit(run_one, *c) for c in call]):
                record(fut.result())

    summary = summarise(runs, args.tasks, args.agents)
    table = format_table(summary)
    print(f"\nfinal greedy evaluation ({args.eval_episodes} episodes per agent), mean over seeds "
          f"[95% bootstrap CI]; budget {args.budget:,} primitive steps; total {time.perf_counter() - start:.0f}s")
    print(table)
    for line in against_controller(summary):
        print(line)
    if plot_curves(runs, args.tasks, args.agents, out / "downstream_curves.png"):
        print(f"learning curves: {out / 'downstream_curves.png'}")
    print(f"results: {out / 'downstream.json'}")
    return summary


if __name__ == "__main__":
    main()
