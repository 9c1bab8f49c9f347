"""Current code: HLSL("CartPole-mod", seed=S).learn() with per-phase checkpoints, then bench_train's final grid metrics.

    python new_ckpt.py SEED OUT
"""

import json
import sys
from pathlib import Path

from sb3_hlsl import HLSL
from sb3_hlsl.envs import make_batch_env
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.diagnostics import DEFAULT_GRID_POINTS, skill_metrics

seed, out = int(sys.argv[1]), sys.argv[2]
model = HLSL("CartPole-mod", seed=seed, checkpoint_dir=f"{out}/checkpoints")
model.learn()
grid = latent_grid(DEFAULT_GRID_POINTS, model.hierarchy.latent_dim)
metrics = {str(level): skill_metrics(model.hierarchy, level, make_batch_env("CartPole-mod", len(grid), seed=12345),
                                     grid).to_dict() for level in range(1, model.n_levels + 1)}
result = {"seed": seed, "env_steps": model.num_timesteps, "metrics": metrics}
Path(f"{out}/result.json").write_text(json.dumps(result, indent=1))
print("done", seed, model.num_timesteps)
