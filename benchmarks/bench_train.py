"""The full HLSL training schedule through the Python API, timed per phase, with the final skill metrics.

Usage::

    python benchmarks/bench_train.py --seed 0 --json benchmarks/results/train_seed0.json
    python benchmarks/bench_train.py --schedule quick                 # a smoke run
    python benchmarks/bench_train.py --env Pendulum-v1 --set length_ties=keep   # one setting changed
    python benchmarks/bench_train.py --seed 0 --lstm reference        # the plain autograd LSTM

It runs exactly what a user runs, ``HLSL("CartPole-mod", seed=s).learn()`` with every default
(``n_threads`` included: the thread count is HLSL's, not this script's; CartPole-mod's recipe of
extensions too: ``--reference`` runs the paper's algorithm, which the timings in
docs/benchmarks.md before 2026-12-18 measured), and times it from
outside with an SB3 callback that sees every iteration's record. Per phase it prints wall and
process CPU time, the sampling / gradient split, env steps and gradient steps; at the end the
wall and CPU per level, gradient steps per second, peak memory, and every level's skill metrics
on the 400-skill grid from reset (measured after the clock stops).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time
from collections import defaultdict
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.callbacks import BaseCallback

from sb3_hlsl import HLSL
from sb3_hlsl.envs import make_batch_env
from sb3_hlsl.model import lstm
from sb3_hlsl.runs.overrides import OverrideError, add_override_arguments, apply_overrides, starting_extensions
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.diagnostics import DEFAULT_GRID_POINTS, skill_metrics
from sb3_hlsl.training.trainer import IterationRecord


class PhaseTimer(BaseCallback):
    """Collects one row per phase from the iteration records HLSL hands its callbacks."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[dict[str, Any]] = []
        self._reset(0, 0)

    def _reset(self, env_steps: int, gradient_steps: int) -> None:
        self.sample = self.train = 0.0
        self.extension_scalars: list[dict[str, float]] = []  # one dict per iteration of the phase
        self.env_steps_at_start, self.gradient_steps_at_start = env_steps, gradient_steps
        self.start, self.cpu_start = time.perf_counter(), time.process_time()

    def _on_step(self) -> bool:
        record: IterationRecord = self.locals["record"]
        self.sample += record.sampling_seconds
        self.train += record.training_seconds
        if record.extension_scalars:
            self.extension_scalars.append(dict(record.extension_scalars))
        if record.phase_done:
            phase = record.phase
            row = {
                "phase": record.phase_index, "level": phase.level, "bootstrap": phase.bootstrap,
                "iterations": phase.iterations,
                "wall_s": round(time.perf_counter() - self.start, 2),
                "cpu_s": round(time.process_time() - self.cpu_start, 2),
                "sampling_s": round(self.sample, 2), "gradient_s": round(self.train, 2),
                "env_steps": record.env_steps - self.env_steps_at_start,
                "gradient_steps": record.gradient_steps - self.gradient_steps_at_start,
                # the trained level's grid metrics from reset, as the trainer measured them (no extra cost)
                "level_metrics": record.metrics.to_dict(),
                # what the extensions logged, per iteration that logged anything (TensorBoard's extensions/*)
                "extension_scalars": self.extension_scalars,
            }
            self.rows.append(row)
            print(
                f"phase {row['phase']:2d} level {phase.level} boot {phase.bootstrap!s:4} C={phase.iterations} "
                f"wall {row['wall_s']:6.1f}s cpu {row['cpu_s']:6.1f}s | sampling {row['sampling_s']:5.1f}s "
                f"gradient {row['gradient_s']:6.1f}s | env steps {row['env_steps']:>10,} "
                f"gradient steps {row['gradient_steps']:>6,} | level {phase.level} success "
                f"{record.metrics.success_rate:6.1%} median length {record.metrics.median_length:5.1f}",
                flush=True,
            )
            self._reset(record.env_steps, record.gradient_steps)
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env", default="CartPole-mod", help="env id (default CartPole-mod)")
    parser.add_argument("--make-kwargs", type=json.loads, default={},
                        help='gym.make keywords as JSON, e.g. \'{"max_episode_steps": 500}\'')
    parser.add_argument("--schedule", choices=["default", "quick"], default="default")
    parser.add_argument("--lstm", choices=lstm.LSTM_BACKENDS, default="cpp", help="LSTM backend (default cpp)")
    parser.add_argument("--json", type=str, default=None, help="write the rows and totals to this file")
    parser.add_argument("--save", type=str, default=None, help="save the trained model to this zip")
    parser.add_argument("--env-scaled", action="store_true",
                        help="size the grid with sb3_hlsl.training.env_scaling.env_scaled_kwargs (for slow envs)")
    parser.add_argument("--grid", type=int, default=None,
                        help="grid_points_per_dim (pins the env-scaled grid, whose speed probe is noisy)")
    add_override_arguments(parser)  # --set FIELD=VALUE, --extension NAME and --reference, as in `sb3-hlsl train`
    args = parser.parse_args()
    lstm.set_lstm_backend(args.lstm)
    if args.lstm == "cpp":
        t0 = time.perf_counter()
        built = lstm.cpp_extension() is not None
        print(f"C++ LSTM extension {'ready' if built else 'NOT available (Python loops)'} in "
              f"{time.perf_counter() - t0:.1f} s (a first build on a machine takes about 40 s; then cached)")
    env: Any = gym.make(args.env, **args.make_kwargs) if args.make_kwargs else args.env
    scaled: dict[str, Any] = {}
    if args.env_scaled:
        from sb3_hlsl.training.env_scaling import env_scaled_kwargs

        scaled = env_scaled_kwargs(env)
        print(f"env-scaled schedule: {scaled}", flush=True)
    if args.grid is not None:
        scaled = {"grid_points_per_dim": args.grid}
    try:
        recipe = starting_extensions(env, 3, args.schedule, args.reference)  # as `sb3-hlsl train` starts
        kwargs = apply_overrides({"schedule": args.schedule, **scaled, "extensions": recipe}, args.overrides,
                                 args.extensions)
    except OverrideError as err:
        parser.error(str(err))
    model = HLSL(env, seed=args.seed, **kwargs)
    print(f"python {platform.python_version()}, torch {torch.__version__}, cpus {os.cpu_count()}, "
          f"HLSL n_threads {model.n_threads} (torch default {torch.get_num_threads()}), LSTM backend {args.lstm}, "
          f"torch.compile: no, env {args.env}, seed {args.seed}, schedule {args.schedule}, extensions "
          f"{[c['name'] for c in model.extensions_config] or 'none (the paper)'}"
          + (f", settings {args.overrides}" if args.overrides else ""), flush=True)
    timer = PhaseTimer()
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(callback=timer)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    per_level: dict[int, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for row in timer.rows:
        for key in ("wall_s", "cpu_s", "sampling_s", "gradient_s", "env_steps", "gradient_steps"):
            per_level[row["level"]][key] += row[key]
    print(f"\ntotal wall {wall:.1f}s ({wall / 60:.2f} min), process CPU {cpu:.1f}s ({cpu / 60:.2f} min), "
          f"env steps {model.num_timesteps:,}, gradient steps {model.trainer.gradient_steps:,}, "
          f"peak RSS {peak_mb:.0f} MB")
    for level, t in sorted(per_level.items()):
        rate = t["gradient_steps"] / t["gradient_s"] if t["gradient_s"] else 0.0
        print(f"  h{level}: wall {t['wall_s']:6.1f}s cpu {t['cpu_s']:6.1f}s sampling {t['sampling_s']:5.1f}s "
              f"gradient {t['gradient_s']:6.1f}s, {int(t['gradient_steps']):,} gradient steps = {rate:5.0f} steps/s "
              f"({1e3 / rate if rate else 0:.2f} ms each)")
    metrics = {}
    grid = latent_grid(DEFAULT_GRID_POINTS, model.hierarchy.latent_dim)
    for level in range(1, model.n_levels + 1):
        batch = make_batch_env(env, len(grid), seed=12345, time_limit=False)
        m = skill_metrics(model.hierarchy, level, batch, grid)
        metrics[level] = m.to_dict()
        travel = ("no position declared" if m.travel_range is None
                  else f"travel range {m.travel_range:7.2f} m, std {m.travel_std:6.2f} m")
        print(f"  metrics level {level}: success {m.success_rate:6.1%} of {m.horizon} steps, median length "
              f"{m.median_length:5.1f}, {travel}")
    if args.save:
        model.save(args.save)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"env": args.env, "make_kwargs": args.make_kwargs, "scaled": scaled, "settings": args.overrides,
                       "extensions": model.extensions_config,
                       "seed": args.seed, "lstm": args.lstm, "torch": torch.__version__,
                       "threads": model.n_threads,
                       "total_s": wall, "cpu_s": cpu, "peak_rss_mb": peak_mb, "env_steps": model.num_timesteps,
                       "gradient_steps": model.trainer.gradient_steps, "phases": timer.rows,
                       "per_level": {str(k): dict(v) for k, v in per_level.items()}, "metrics": metrics}, f, indent=1)


if __name__ == "__main__":
    main()
