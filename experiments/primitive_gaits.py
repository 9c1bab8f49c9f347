"""Do a model's primitives move when held? Each grid code of level 1 held from reset, as ``Travel`` probes.

Usage::

    python experiments/primitive_gaits.py runs/mujoco/hopper_held_seed{0,1,2}.zip --json out.json

A primitive is a state-conditioned policy: held for many steps it is a whole gait. This holds every
code of the model's own training grid (13 x 13 on Hopper) from reset for level 2's horizon (70
steps; ``--steps``), deterministic, stopping at a fall, on the seed-0 starts, and prints the share
that lasts the horizon and how far the survivors' torso moves (|x| at the end minus the start). It is
the quantity ``Travel(bottom_level=1, survivors_only=True)`` ranks in level 1's selection, read on
finished models, so a run with that term can be compared with one without.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_hlsl import HLSL
from sb3_hlsl.envs import env_descriptor, make_batch_env
from sb3_hlsl.extensions.travel import hold_primitives, travel_distance


def primitive_gaits(path: Path, steps: int | None, seed: int) -> dict[str, Any]:
    model = HLSL.load(path)
    grid = model.trainer.grid
    if model.train_env_id is None:
        raise SystemExit(f"{path}: the model does not name the env it trained on; it cannot be probed here")
    env = make_batch_env(model.train_env_id, len(grid), seed=seed, time_limit=False)
    try:
        dims = env_descriptor(env).behaviour_dims
        batch = hold_primitives(model.hierarchy, grid, env, steps)
    finally:
        env.close()
    lengths = batch.lengths.numpy()
    survived = lengths == batch.horizon
    moved = travel_distance(batch, survived, dims, survivors_only=True)[survived]  # over the whole hold
    return {
        "model": str(path), "steps": batch.horizon, "n_codes": len(lengths),
        "survival": float(survived.mean()), "median_length": float(np.median(lengths)),
        "survivor_travel_median": float(np.median(moved)) if moved.size else None,
        "survivor_travel_max": float(moved.max()) if moved.size else None,
        "survivors_over_0.3m": int((moved > 0.3).sum()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+", type=Path)
    parser.add_argument("--steps", type=int, default=None, help="steps each code is held (default: level 2's horizon)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    rows = []
    for path in args.models:
        row = primitive_gaits(path, args.steps, args.seed)
        rows.append(row)
        med, top = row["survivor_travel_median"], row["survivor_travel_max"]
        print(f"{path.stem:32s} survive {row['steps']} steps {row['survival']:6.1%} (median length "
              f"{row['median_length']:.0f}); survivors move median {med if med is None else round(med, 2)} m, "
              f"max {top if top is None else round(top, 2)} m, {row['survivors_over_0.3m']} over 0.3 m")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
