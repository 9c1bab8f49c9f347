"""Several seeds of the default schedule at once: wall time against one seed alone, throughput, the leaderboard.

::

    python benchmarks/bench_seeds.py --seeds 0 1 2 3 --workers 2 --out runs/bench_seeds \\
        --json benchmarks/results/seeds/process_4seeds_2workers.json
    python benchmarks/bench_seeds.py ... --backend ray

It runs exactly ``train_seeds("CartPole-mod", seeds, out, backend=..., workers=...)`` with every
default (numbers-only reports on the 20 x 20 grid), times it from outside, and prints:

- the sweep's wall time, and the wall time of each seed (from its result.json);
- against ``--single-wall`` (seconds of one seed alone on this machine, e.g. from
  ``bench_train.py``): the speed-up over running the seeds one after another;
- throughput: env steps and gradient steps per second of wall time, per core used;
- the leaderboard, with the spread of each metric across seeds and the winner.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import time

import torch

from sb3_hlsl import HLSL, train_seeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--backend", choices=("process", "ray"), default="process")
    parser.add_argument("--out", default="runs/bench_seeds", help="the sweep's folder (default %(default)s)")
    parser.add_argument("--schedule", default="default")
    parser.add_argument("--single-wall", type=float, default=None,
                        help="seconds one seed takes alone on this machine (for the speed-up)")
    parser.add_argument("--json", default=None, help="write the numbers here")
    args = parser.parse_args()

    print(f"torch {torch.__version__}, {os.cpu_count()} cores, {platform.machine()}, python {sys.version.split()[0]}; "
          f"backend {args.backend}, {args.workers} workers, one torch thread per seed", flush=True)
    started = time.perf_counter()
    cpu_started = os.times()
    board, _ = train_seeds("CartPole-mod", args.seeds, args.out, backend=args.backend, workers=args.workers,
                           force=True, progress="lines", load_best=False, images=False, schedule=args.schedule)
    wall = time.perf_counter() - started
    cpu_done = os.times()
    children_cpu = (cpu_done.children_user - cpu_started.children_user) + (
        cpu_done.children_system - cpu_started.children_system)

    out = pathlib.Path(args.out)
    seeds: list[dict] = []
    for record in board:
        entry = record.to_dict()
        model_path = out / record.folder / "model.zip"
        entry["gradient_steps"] = HLSL.load(model_path).trainer.gradient_steps if model_path.is_file() else None
        seeds.append(entry)
    done = [s for s in seeds if s["status"] == "done"]
    env_steps = sum(s["env_steps"] for s in done)
    gradient_steps = sum(s["gradient_steps"] or 0 for s in done)
    per_seed = [s["wall_seconds"] for s in done]
    cores = min(args.workers, len(args.seeds))
    summary = {
        "backend": args.backend, "workers": args.workers, "seeds": args.seeds, "schedule": args.schedule,
        "torch": torch.__version__, "cores": os.cpu_count(),
        "wall_seconds": wall, "children_cpu_seconds": children_cpu if args.backend == "process" else None,
        "seed_wall_seconds": {s["seed"]: s["wall_seconds"] for s in done},
        "env_steps": env_steps, "gradient_steps": gradient_steps,
        "env_steps_per_core_second": env_steps / (wall * cores),
        "gradient_steps_per_core_second": gradient_steps / (wall * cores),
        "single_wall_seconds": args.single_wall,
        "speedup_vs_sequential": None if args.single_wall is None else len(args.seeds) * args.single_wall / wall,
        "best_seed": board.best.seed if board.best else None,
        "leaderboard": seeds,
    }
    print(f"\nsweep wall {wall / 60:.2f} min for {len(args.seeds)} seeds; per seed "
          f"{', '.join(f'{w / 60:.2f}' for w in per_seed)} min (median {statistics.median(per_seed) / 60:.2f})")
    if args.single_wall is not None:
        print(f"{len(args.seeds)} x one seed alone: {len(args.seeds) * args.single_wall / 60:.2f} min -> speed-up "
              f"{summary['speedup_vs_sequential']:.2f}x on {cores} workers")
    print(f"throughput per core: {summary['env_steps_per_core_second']:,.0f} env steps/s, "
          f"{summary['gradient_steps_per_core_second']:.1f} gradient steps/s")
    print(board.markdown_table())
    n_levels = max(len(s["levels"]) for s in done) if done else 0
    for level in range(1, n_levels + 1):
        for key in ("success_rate", "travel_range"):
            entries = [s["levels"][f"level_{level}"][key] for s in done]
            values = [v for v in entries if v is not None]
            if values:
                print(f"level {level} {key}: min {min(values):.3g}, median {statistics.median(values):.3g}, "
                      f"max {max(values):.3g}")
    print(f"winner: seed {summary['best_seed']}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
