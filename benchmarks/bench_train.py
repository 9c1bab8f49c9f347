"""Full HLSL training schedule on CartPole-mod: wall time per phase, env/gradient steps, skill metrics.

Usage::

    python benchmarks/bench_train.py --seed 0            # the default 19-phase schedule
    python benchmarks/bench_train.py --schedule quick    # a smoke run

Prints one line per phase (sampling and gradient time apart) and, after each level's last
phase, the skill metrics of every level on the 400-skill grid from reset.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import torch

from sb3_hlsl import HLSL
from sb3_hlsl.envs import make_batch_env
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.diagnostics import skill_metrics
from sb3_hlsl.training.trainer import HLSLTrainer, IterationRecord, TrainerHooks


class PhaseTimer(TrainerHooks):
    def __init__(self, trainer: HLSLTrainer, n_levels: int, out: list[dict]) -> None:
        self.trainer = trainer
        self.n_levels = n_levels
        self.out = out
        self.sample = self.train = 0.0
        self.steps_at_start = 0
        self.grads_at_start = 0
        self.start = time.perf_counter()
        self.cpu_start = time.process_time()

    def on_iteration_end(self, record: IterationRecord) -> None:
        self.sample += record.sampling_seconds
        self.train += record.training_seconds
        if not record.phase_done:
            return
        tr = self.trainer
        phase = record.phase
        row = {
            "phase": record.phase_index,
            "level": phase.level,
            "bootstrap": phase.bootstrap,
            "iterations": phase.iterations,
            "wall_s": round(time.perf_counter() - self.start, 2),
            "cpu_s": round(time.process_time() - self.cpu_start, 2),
            "sampling_s": round(self.sample, 2),
            "gradient_s": round(self.train, 2),
            "env_steps": record.env_steps - self.steps_at_start,
            "gradient_steps": record.gradient_steps - self.grads_at_start,
        }
        print(
            f"phase {row['phase']:2d} level {phase.level} boot {phase.bootstrap!s:4} C={phase.iterations} "
            f"wall {row['wall_s']:7.1f}s  cpu {row['cpu_s']:7.1f}s  "
            f"sampling {row['sampling_s']:6.1f}s  gradient {row['gradient_s']:6.1f}s  "
            f"env steps {row['env_steps']:>10,}  gradient steps {row['gradient_steps']:>6,}",
            flush=True,
        )
        later = [p.level for p in tr.schedule[record.phase_index + 1 :]]
        if phase.level not in later or record.schedule_done:
            metrics = {}
            for level in range(2, self.n_levels + 1):
                if level > max(p.level for p in tr.schedule[: record.phase_index + 1]):
                    break
                grid = latent_grid(20, tr.hierarchy.latent_dim)
                env = make_batch_env(tr.env_template, len(grid), seed=12345)
                m = skill_metrics(tr.hierarchy, level, env, grid)
                metrics[level] = m.to_dict()
                print(
                    f"    metrics level {level}: reach {m.horizon}: {m.success_rate:6.1%}  median length "
                    f"{m.median_length:6.1f}  travel range {m.travel_range:7.2f} m  std {m.travel_std:6.2f} m",
                    flush=True,
                )
            row["metrics"] = metrics
        self.out.append(row)
        self.sample = self.train = 0.0
        self.steps_at_start = record.env_steps
        self.grads_at_start = record.gradient_steps
        self.start = time.perf_counter()
        self.cpu_start = time.process_time()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--schedule", choices=["default", "quick"], default="default")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=str, default=None, help="write per-phase rows to this file")
    parser.add_argument("--save", type=str, default=None, help="save the trained model to this zip")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"python {platform.python_version()}, torch {torch.__version__}, cpus {os.cpu_count()}, "
          f"threads {torch.get_num_threads()}, seed {args.seed}, schedule {args.schedule}", flush=True)
    # Built through HLSL so the networks are initialised exactly as HLSL(seed=...) initialises them.
    model = HLSL("CartPole-mod", schedule=args.schedule, seed=args.seed)
    trainer = model.trainer
    n_levels = model.n_levels
    rows: list[dict] = []
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    trainer.run(PhaseTimer(trainer, n_levels, rows))
    total = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    print(f"total wall {total:.1f}s ({total / 60:.1f} min), process CPU {cpu:.1f}s ({cpu / 60:.1f} min), "
          f"env steps {trainer.env_steps:,}, "
          f"gradient steps {trainer.gradient_steps:,}", flush=True)
    if args.save:
        model.save(args.save)  # num_timesteps is the trainer's env_steps
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"seed": args.seed, "total_s": total, "env_steps": trainer.env_steps,
                       "cpu_s": cpu, "gradient_steps": trainer.gradient_steps, "phases": rows}, f, indent=1)


if __name__ == "__main__":
    main()
