"""How much each primitive retraining phase breaks level 2, per run, and whether two groups of runs differ.

Usage::

    python experiments/composition_drops.py --old runs/old/seed_* --new runs/new/seed_* --json drops.json

Each RUN folder needs the per-phase checkpoints of a default-schedule run
(``RUN/checkpoints/phase_XX_levelL.zip``, as ``checkpoint_dir`` or ``sb3-hlsl train`` write
them). Level 2 is measured on the 400-skill grid, argmax, 70 steps, from the reset states of seed
12345 (the composition guard's measurement) at the checkpoint before every level-1 phase after the
first and at that phase's own checkpoint. Per run it reports each phase's drop and the largest.

Why: a level-1 phase bootstrapped on the levels above retrains the primitives, and level 2's
frozen decoder then picks level-1 codes whose behaviour has moved; level 2 can lose most of its
success without any metric of level 1 showing it (docs/benchmarks.md, "The composition guard").
Usually the next level-2 phase heals it; sometimes it does not and the run collapses. The
largest drop per run is the statistic; the two groups are compared by an exact one-sided
permutation test of its rank sum (``--new`` larger), and two-sided as a check.
"""

from __future__ import annotations

import argparse
import glob
import json
import re
import warnings
from pathlib import Path

import numpy as np
import torch

from sb3_hlsl import HLSL
from sb3_hlsl.envs import make_batch_env
from sb3_hlsl.evaluation.statistics import rank_sum_p
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.diagnostics import metrics_from_batch


def level2_success(path: str, grid: torch.Tensor) -> float:
    hierarchy = HLSL.load(path).policy.hierarchy
    env = make_batch_env("CartPole-mod", len(grid), time_limit=False)
    env.seed(12345)
    batch, _ = rollout(hierarchy, 2, grid, env, generator=torch.Generator().manual_seed(12345))
    return metrics_from_batch(batch, 2, hierarchy.horizon(2), None).success_rate  # as the guard measures it


def run_drops(run: str, grid: torch.Tensor) -> dict:
    """{phase: (level-2 success before, after)} over the run's primitive retraining phases."""
    checkpoints = sorted(glob.glob(f"{run}/checkpoints/phase_*_level*.zip"))
    if not checkpoints:
        raise FileNotFoundError(f"{run}: no checkpoints/phase_XX_levelL.zip (train with checkpoint_dir)")
    phases, before = {}, None
    for checkpoint in checkpoints:
        level = int(re.search(r"level(\d)", Path(checkpoint).name).group(1))
        phase = int(re.search(r"phase_(\d+)", Path(checkpoint).name).group(1))
        success = level2_success(checkpoint, grid) if phase >= 1 else None
        if level == 1 and phase > 0 and before is not None:
            phases[phase] = (before, success)
        before = success
    drops = [b - a for b, a in phases.values()]
    below_half = sum(a < 0.5 * b for b, a in phases.values())
    return {"run": run, "phases": phases, "largest_drop": max(drops), "below_half": below_half}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--old", nargs="+", required=True, help="run folders of the baseline")
    parser.add_argument("--new", nargs="+", required=True, help="run folders of the candidate")
    parser.add_argument("--json", type=str, default=None)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    grid = torch.from_numpy(latent_grid(20, 2))
    result: dict = {}
    for side in ("old", "new"):
        result[side] = [run_drops(run, grid) for run in getattr(args, side)]
        for r in result[side]:
            cells = " ".join(f"p{p}:{b:.2f}->{a:.2f}{' !!' if a < 0.5 * b else ''}"
                             for p, (b, a) in r["phases"].items())
            print(f"{side} {r['run']}: largest drop {r['largest_drop']:.2f} | {cells}", flush=True)
    old = np.array([r["largest_drop"] for r in result["old"]])
    new = np.array([r["largest_drop"] for r in result["new"]])
    one_sided, two_sided = rank_sum_p(old, new)
    result.update({"p_new_larger": one_sided, "p_two_sided": two_sided})
    print(f"largest drop per run: old median {np.median(old):.2f} {np.round(np.sort(old), 2).tolist()}, "
          f"new median {np.median(new):.2f} {np.round(np.sort(new), 2).tolist()}; exact rank-sum p (new larger) "
          f"{one_sided:.3f}, two-sided {two_sided:.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
