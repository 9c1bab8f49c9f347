"""Optuna study of PPO / SAC settings over SkillWrapper at a fixed primitive-step budget (rl-zoo3's method).

Each trial samples settings from rl-zoo3-like ranges, trains one agent per model in ``--models``
through :func:`bench_skill_agents.run_one` (the same code the benchmark tables come from) and
scores the trial by the mean final greedy return over the models. TPE sampler (seeded), the study
stored in ``<out>/study.db`` so an interrupted study resumes with the same command. The sampled
values are what ``--set`` of ``bench_skill_agents.py`` takes, so the best trial re-runs as::

    python experiments/bench_skill_agents.py --set gradient_steps=8 learning_rate=0.0007 ... --seeds 5

Needs Optuna (``pip install -e ".[tune]"``). Usage::

    python experiments/tune_skill_agents.py --algo SAC --level 2 --models A.zip B.zip --budget 100000 \\
        --trials 12 --out experiments/results/tuning/sac_l2_hold

``--agent-seeds 3`` scores each trial on three agent seeds per model (a one-seed trial ranks
noise as much as settings); ``--decision-steps 3 5 7`` makes the decision interval a searched
parameter (``--decision-steps`` of ``bench_skill_agents.py`` re-runs the best one).

Writes ``<out>/trials.json`` (every trial's settings, returns per model and agent seed, model-major,
and seconds) after each trial.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
from typing import Any

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_downstream import machine
from bench_skill_agents import run_one

NET_ARCH = {"small": [64, 64], "medium": [256, 256]}


def sample(trial: Any, algo: str) -> dict[str, Any]:
    """Settings for one trial; the names are ``bench_skill_agents.py --set`` keys."""
    if algo == "SAC":
        return {
            "gradient_steps": trial.suggest_categorical("gradient_steps", [1, 2, 4, 8]),
            "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
            "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256]),
            "tau": trial.suggest_float("tau", 0.005, 0.08, log=True),
            "gamma_step": 1.0 - trial.suggest_float("one_minus_gamma_step", 2e-4, 5e-3, log=True),
            "learning_starts": trial.suggest_categorical("learning_starts", [50, 200, 500]),
            "net_arch": NET_ARCH[trial.suggest_categorical("net_arch", list(NET_ARCH))],
        }
    n_envs = trial.suggest_categorical("n_envs", [4, 8, 16])
    return {
        "n_envs": n_envs,
        "n_steps": trial.suggest_categorical("n_steps", [16, 32, 64, 128]),
        "batch_size": trial.suggest_categorical("batch_size", [32, 64, 128]),
        "n_epochs": trial.suggest_categorical("n_epochs", [5, 10, 20]),
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "gae_lambda": trial.suggest_categorical("gae_lambda", [0.8, 0.9, 0.95]),
        "gamma_step": 1.0 - trial.suggest_float("one_minus_gamma_step", 2e-4, 5e-3, log=True),
        "log_std_init": trial.suggest_float("log_std_init", -2.0, 0.0),
        "ent_coef": trial.suggest_float("ent_coef", 1e-6, 1e-2, log=True),
        "net_arch": NET_ARCH[trial.suggest_categorical("net_arch", list(NET_ARCH))],
    }


def main(argv: list[str] | None = None) -> None:
    import optuna

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=("PPO", "SAC"), default="SAC")
    parser.add_argument("--level", type=int, default=2)
    parser.add_argument("--models", nargs="+", required=True)
    parser.add_argument("--task", default="CartPole-mod-hold")
    parser.add_argument("--budget", type=int, default=100_000)
    parser.add_argument("--decision-steps", type=int, nargs="+", default=None,
                        help="primitive steps per decision; several values make it a searched parameter "
                             "(default: the wrapper's, the level's horizon)")
    parser.add_argument("--agent-seeds", type=int, default=1,
                        help="agent seeds per model and trial: a trial scores the mean over models x seeds "
                             "(one seed ranks noise as much as settings: docs/downstream.md)")
    parser.add_argument("--trials", type=int, default=12)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--enqueue", default=None, help="a Python dict literal of trial params to try first "
                                                          "(e.g. rl-zoo3's CartPole-v1 settings)")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    storage = f"sqlite:///{(out / 'study.db').resolve()}"
    sampler = optuna.samplers.TPESampler(seed=args.seed, n_startup_trials=min(6, args.trials))
    study = optuna.create_study(study_name="skill_agents", storage=storage, direction="maximize",
                                sampler=sampler, load_if_exists=True)
    if args.enqueue and not study.trials:
        import ast

        study.enqueue_trial(ast.literal_eval(args.enqueue))
    log_path = out / "trials.json"
    log: dict[str, Any] = json.loads(log_path.read_text()) if log_path.exists() else {
        "config": {"command": " ".join(["python", *sys.argv]), "machine": machine()}, "trials": []}

    if args.agent_seeds < 1:
        parser.error(f"--agent-seeds must be >= 1, got {args.agent_seeds}")
    intervals = args.decision_steps or [None]

    def objective(trial: Any) -> float:
        overrides = sample(trial, args.algo)
        steps = intervals[0] if len(intervals) == 1 else trial.suggest_categorical("decision_steps", intervals)
        start = time.perf_counter()
        returns = []  # models x agent seeds, model-major
        for model in args.models:
            for k in range(args.agent_seeds):
                job = {"model": model, "level": args.level, "seed": args.seed + trial.number * args.agent_seeds + k,
                       "algo": args.algo, "task": args.task, "task_kwargs": {}, "budget": args.budget, "curve": [],
                       "eval_episodes": args.eval_episodes, "decision_steps": steps, "latent_scale": None,
                       "overrides": overrides}
                returns.append(run_one(job)["eval_return"])
        value = float(np.mean(returns))
        log["trials"].append({"number": trial.number, "params": trial.params, "set": overrides,
                              "returns": returns, "value": value, "seconds": round(time.perf_counter() - start, 1)})
        log_path.write_text(json.dumps(log, indent=1))
        print(f"trial {trial.number}: {value:.1f} {returns} {overrides} ({time.perf_counter() - start:.0f}s)",
              flush=True)
        return value

    remaining = args.trials - len([t for t in study.trials if t.state.is_finished()])
    if remaining > 0:
        study.optimize(objective, n_trials=remaining)
    best = study.best_trial
    print(f"best trial {best.number}: {best.value:.1f} {best.params}")
    log["best"] = {"number": best.number, "value": best.value, "params": best.params}
    log_path.write_text(json.dumps(log, indent=1))


if __name__ == "__main__":
    main()
