"""What skill selection does on an env that never ends early (issue 22): the grid scored as training scores it.

::

    python experiments/selection_without_ends.py runs/continuous/pendulum_seed0.zip \\
        runs/continuous/mcc_seed0_alone.zip runs/sweep/seed_0/model.zip \\
        --json experiments/results/continuous/selection_without_ends.json

For every level >= 2 of each trained model, the 20 x 20 grid's skills run once from reset on the
model's own env (one greedy rollout each, as ``_select_level`` scores them), the encoder gives
each trajectory's KL, and the weights ``exp(KL) * max(T - floor, 0)^2`` are formed with the
trainer's own functions. Reported per level:

- ``full_length``: the share of trajectories that last the whole horizon (1.0: the length factor
  is the same for every skill);
- ``corr_logw_kl``: the correlation of the log weight with KL alone (1.0: selection is by KL);
- ``n_eff``: 1 / sum p^2 of the selection probabilities, out of 400 (how many grid skills the
  selection effectively spreads over);
- ``distinct``: grid skills with at least one copy in one residual resampling of 400;
- ``top10_share``: the probability mass of the 10 heaviest grid skills;
- the KL's spread (min, median, max), which alone sets the weights when lengths tie.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np
import torch

from sb3_hlsl import HLSL
from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid, logsumexp, residual_resample, selection_log_weights
from sb3_hlsl.training.loss import kl_standard_normal


def level_selection(model: HLSL, env_id: str, level: int, seed: int) -> dict[str, float]:
    hierarchy = model.hierarchy
    settings = model.trainer.settings
    grid = torch.from_numpy(latent_grid(settings.grid_points_per_dim, hierarchy.latent_dim))  # (400, latent)
    env = make_batch_env(env_id, len(grid), seed, time_limit=False)  # as training: no episode cap
    try:
        batch, _ = rollout(hierarchy, level, grid, env)
    finally:
        env.close()
    with torch.no_grad():
        mu, logvar = hierarchy.encode(level, batch.observations, lengths=batch.lengths)
    kl = kl_standard_normal(mu, logvar).double().numpy()  # (400,)
    lengths = batch.lengths.numpy().astype(np.float64)  # (400,)
    horizon = hierarchy.horizon(level)
    log_w = selection_log_weights(kl, lengths, settings.length_floor_ratio * horizon)
    p = np.exp(log_w - logsumexp(log_w))  # (400,) selection probabilities
    finite = np.isfinite(log_w)
    corr = float(np.corrcoef(log_w[finite], kl[finite])[0, 1]) if finite.sum() > 2 and kl.std() > 0 else float("nan")
    picks = residual_resample(log_w, len(grid), np.random.default_rng(seed))
    return {
        "level": level,
        "full_length": float((lengths >= horizon).mean()),
        "median_length": float(np.median(lengths)),
        "zero_weight": float((~finite).mean()),
        "corr_logw_kl": corr,
        "n_eff": float(1.0 / np.sum(p * p)),
        "distinct": len(np.unique(picks)),
        "top10_share": float(np.sort(p)[-10:].sum()),
        "kl_min": float(kl.min()),
        "kl_median": float(np.median(kl)),
        "kl_max": float(kl.max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+", type=pathlib.Path)
    parser.add_argument("--seed", type=int, default=0, help="reset seed of the scoring rollouts")
    parser.add_argument("--json", type=pathlib.Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for path in args.models:
        model = HLSL.load(path, device="cpu")
        env_id = getattr(model, "train_env_id", None) or "CartPole-mod"
        for level in range(2, model.n_levels + 1):
            row = {"model": str(path), "env": env_id, **level_selection(model, env_id, level, args.seed)}
            rows.append(row)
            print(f"{path} ({env_id}) level {level}: full length {row['full_length']:.0%}, "
                  f"corr(log w, KL) {row['corr_logw_kl']:.3f}, N_eff {row['n_eff']:.1f} of 400, "
                  f"distinct {row['distinct']}, top-10 mass {row['top10_share']:.0%}, "
                  f"KL {row['kl_min']:.2f} / {row['kl_median']:.2f} / {row['kl_max']:.2f}", flush=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"command": "python experiments/selection_without_ends.py "
                                         + " ".join(map(str, args.models)), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
