"""Old code (26cfca9) run exactly as its bench_train.py runs it, plus a model checkpoint after every phase.

    PYTHONPATH=<checkout of 26cfca9> python old_ckpt.py SEED OUT

PYTHONPATH must name the old checkout first (``git worktree add ../old 26cfca9``); this copy
differs from the one that ran only in layout.
"""

import json
import os
import sys
import time
from pathlib import Path

if not os.environ.get("PYTHONPATH"):
    sys.exit("set PYTHONPATH to a checkout of 26cfca9 (git worktree add ../old 26cfca9; PYTHONPATH=../old)")
sys.path.insert(0, os.path.join(os.environ["PYTHONPATH"].split(os.pathsep)[0], "benchmarks"))

import bench_train as old_bench  # the old checkout's script
import torch

from sb3_hlsl import HLSL

seed, out = int(sys.argv[1]), sys.argv[2]
os.makedirs(f"{out}/checkpoints", exist_ok=True)
torch.set_num_threads(1)
model = HLSL("CartPole-mod", schedule="default", seed=seed)
trainer = model.trainer
rows: list = []


class Saving(old_bench.PhaseTimer):
    def on_iteration_end(self, record):  # type: ignore[no-untyped-def]
        super().on_iteration_end(record)
        if record.phase_done:
            model.num_timesteps = trainer.env_steps
            model.save(f"{out}/checkpoints/phase_{record.phase_index:02d}_level{record.phase.level}.zip")


t0 = time.perf_counter()
trainer.run(Saving(trainer, model.n_levels, rows))
print(f"total wall {time.perf_counter() - t0:.1f}s env steps {trainer.env_steps:,} "
      f"gradient steps {trainer.gradient_steps:,}")
result = {"seed": seed, "env_steps": trainer.env_steps, "gradient_steps": trainer.gradient_steps, "phases": rows}
Path(f"{out}/result.json").write_text(json.dumps(result, indent=1))
