"""Level-2 success before and after each primitive retraining phase, from a run's phase checkpoints.

Usage: ``python level2_after_primitive_retraining.py RUN_FOLDER [RUN_FOLDER ...]``. For every
level-1 phase after the first, prints level 2's success (the 400-skill grid, argmax, from the
reset states of seed 12345, as the composition guard measures it) of the checkpoint before the
phase and of the phase's own checkpoint; "!!" marks a drop below half.
"""

from __future__ import annotations

import glob
import re
import sys
import warnings

import torch

from sb3_hlsl import HLSL
from sb3_hlsl.envs import make_batch_env
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid


def main() -> None:
    warnings.filterwarnings("ignore")
    grid = torch.from_numpy(latent_grid(20, 2))
    env = make_batch_env("CartPole-mod", len(grid), time_limit=False)

    def level2_success(path: str) -> float:
        hierarchy = HLSL.load(path).policy.hierarchy
        env.seed(12345)
        batch, _ = rollout(hierarchy, 2, grid, env, generator=torch.Generator().manual_seed(12345))
        return float((batch.lengths >= hierarchy.horizon(2)).double().mean())

    for run in sys.argv[1:]:
        out, before = [], None
        for checkpoint in sorted(glob.glob(f"{run}/checkpoints/phase_*_level*.zip")):
            level = int(re.search(r"level(\d)", checkpoint).group(1))
            phase = int(re.search(r"phase_(\d+)", checkpoint).group(1))
            if level == 1 and phase > 0 and before is not None:
                after = level2_success(checkpoint)
                out.append(f"p{phase}:{before:.2f}->{after:.2f}{' !!' if after < 0.5 * before else ''}")
            if phase >= 1:
                before = level2_success(checkpoint)
        print(run, " ".join(out), flush=True)


if __name__ == "__main__":
    main()
