"""Grid metrics of a saved model, in bench_train's JSON shape (for a model trained elsewhere).

    python benchmarks/results/quality_5seeds/metrics_of_model.py MODEL.zip OUT.json SEED
"""

import json
import sys
from pathlib import Path

import torch

from sb3_hlsl import HLSL
from sb3_hlsl.envs import make_batch_env
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.diagnostics import DEFAULT_GRID_POINTS, skill_metrics

torch.set_num_threads(1)
model = HLSL.load(sys.argv[1])
grid = latent_grid(DEFAULT_GRID_POINTS, model.hierarchy.latent_dim)
metrics = {}
for level in range(1, model.n_levels + 1):
    m = skill_metrics(model.hierarchy, level, make_batch_env("CartPole-mod", len(grid), seed=12345), grid)
    metrics[str(level)] = m.to_dict()
record = {"seed": int(sys.argv[3]), "source": sys.argv[1], "metrics": metrics}
Path(sys.argv[2]).write_text(json.dumps(record, indent=1))
print(metrics["2"]["success_rate"], metrics["3"]["success_rate"], metrics["3"]["travel_range"])
