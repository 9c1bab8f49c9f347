"""Train an HLSL skill hierarchy on CartPole-mod, with TensorBoard logs and per-phase checkpoints.

Usage::

    python examples/train_skills.py                                   # quick schedule, ~1 minute
    python examples/train_skills.py --schedule default --out runs/m   # the paper's 19 phases (~15 min)
    tensorboard --logdir runs/skills/tb

Writes ``<out>/hlsl.zip`` (load it with ``HLSL.load`` or pass its path to ``SkillWrapper``),
``<out>/checkpoints/phase_XX_levelL.zip`` after every phase (so an interrupted run loses at most one
phase) and TensorBoard event files under ``<out>/tb``.
"""

from __future__ import annotations

import argparse
import pathlib
import time

import torch

from sb3_hlsl import HLSL


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="CartPole-mod", help="Gymnasium id of the training env")
    parser.add_argument("--schedule", choices=["quick", "default"], default="quick",
                        help="'quick': every level once, small data (smoke test); 'default': the paper's schedule")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/skills", help="output folder (model, checkpoints, TensorBoard)")
    parser.add_argument("--grid-points", type=int, default=None,
                        help="skill grid points per latent dimension (default: 5 quick, 20 default)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (the networks are tiny: more threads rarely help)")
    parser.add_argument("--no-tensorboard", action="store_true", help="do not write TensorBoard logs")
    parser.add_argument("--verbose", type=int, default=1, help="0 silent, 1 one line per iteration")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> pathlib.Path:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    grid = {} if args.grid_points is None else {"grid_points_per_dim": args.grid_points}  # None: the schedule's
    model = HLSL(
        args.env,
        schedule=args.schedule,
        **grid,
        checkpoint_dir=out / "checkpoints",
        tensorboard_log=None if args.no_tensorboard else str(out / "tb"),
        verbose=args.verbose,
        seed=args.seed,
    )
    start = time.perf_counter()
    model.learn()
    path = out / "hlsl.zip"
    model.save(path)
    print(f"trained {args.schedule!r} schedule in {time.perf_counter() - start:.1f}s, "
          f"{model.num_timesteps:,} env steps; saved {path}")
    return path


if __name__ == "__main__":
    main()
