"""Which skills of an HLSL MountainCarContinuous model reach the flag when simply held (issue 22).

::

    python experiments/mcc_flag_probe.py runs/continuous/mcc_seed*.zip

Each of a 7 x 7 percentile grid of codes is held from reset for 490 steps (level 1: the same code
for all 490 steps; level 2: 7 top steps of 70; level 3: one 490-step skill), without the episode
cap, on the NumPy twin. Printed per level: the codes whose car reached the flag (the env's own
termination, x >= 0.45), and the highest and lowest x any of them reached.
"""

from __future__ import annotations

import sys

import torch

from sb3_hlsl import HLSL
from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid

#: (level, rollout keywords) for 490 env steps at every level
HELD = ((1, {"n_steps": 490}), (2, {"n_top_steps": 7}), (3, {"n_top_steps": 1}))


def main() -> None:
    torch.set_num_threads(1)
    grid = torch.from_numpy(latent_grid(7, 2))  # (49, 2)
    for path in sys.argv[1:]:
        hierarchy = HLSL.load(path, device="cpu").hierarchy
        for level, kwargs in HELD:
            env = make_batch_env("MountainCarContinuous-v0", len(grid), 0, time_limit=False)
            batch, _ = rollout(hierarchy, level, grid, env, **kwargs)
            x = batch.observations.numpy()[..., 0]  # (49, T): the car's position
            print(f"{path} level {level}: {int(batch.terminated.numpy().sum())} of {len(grid)} reach the flag; "
                  f"x from {x.min():+.2f} to {x.max():+.2f}")


if __name__ == "__main__":
    main()
