"""Which skills of an HLSL MountainCarContinuous model reach the flag when simply held (issue 22).

::

    python experiments/mcc_flag_probe.py runs/continuous/mcc_seed*.zip

Each of a 7 x 7 percentile grid of codes is held from reset for 490 steps (level 1: the same code
for all 490 steps; level 2: 7 top steps of 70; level 3: one 490-step skill), without the episode
cap, on the NumPy twin. Printed per level: the codes whose car reached the flag (the env's own
termination, x >= 0.45), and the highest and lowest x any of them reached. Then what level 1's
codes do as actions, on a 7 x 5 grid of states (x in [-1.1, 0.4], velocity in [-0.05, 0.05]): the
range of the per-code mean action over the states (how much of the box [-1, 1] the codes span),
the mean |action|, and the largest per-code mean of ``action * sign(velocity)`` (> 0: the code
pushes along the motion, the energy-pumping swing a held code needs to reach the flag).
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from sb3_hlsl import HLSL
from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.model import SkillHierarchy
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid

#: (35, 2) MountainCar states [x, velocity] on which level 1's codes are read as actions
STATES = torch.tensor([[x, v] for x in np.linspace(-1.1, 0.4, 7) for v in np.linspace(-0.05, 0.05, 5)],
                      dtype=torch.float32)


def level1_code_actions(hierarchy: SkillHierarchy, codes: torch.Tensor) -> np.ndarray:
    """(states, codes): the mean (normalised) action of every level-1 code in every one of :data:`STATES`."""
    with torch.no_grad():
        obs, z = STATES.repeat_interleave(len(codes), 0), codes.float().repeat(len(STATES), 1)
        mean = hierarchy.primitive_policy(obs, z)
    return mean.reshape(len(STATES), len(codes)).numpy()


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
        mean = level1_code_actions(hierarchy, grid)  # (states, codes)
        per_code = mean.mean(axis=0)
        pump = (mean * np.sign(STATES[:, 1].numpy())[:, None]).mean(axis=0)
        print(f"{path} level 1 actions: per-code mean from {per_code.min():+.2f} to {per_code.max():+.2f}, "
              f"mean |a| {np.abs(mean).mean():.2f}, largest mean a*sign(v) {pump.max():+.2f}")


if __name__ == "__main__":
    main()
