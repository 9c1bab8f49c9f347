"""Which skills ``diversity`` and ``travel`` give the data to: one level's selection, scored with and without them.

The selection of levels >= 2 weighs each grid skill by exp(KL) x max(T - floor, 0)^2 of one argmax
rollout from reset (:func:`~sb3_hlsl.sampling.selection.selection_log_weights`); ``diversity`` adds
``weight x novelty`` (:func:`~sb3_hlsl.extensions.diversity.behaviour_novelty` of the travel over
the shortest candidate rollout and the speed at its end). This scores a saved model's training grid
once, from reset states of ``--seed``. For the paper's selection and the novelty's two densities
(``diversity.density``: leave-one-out, unbounded; each skill in its own, bounded) it prints the
effective share (Kish, of the candidates) and the weight-averaged survival, length, travel over
the window and final travel: where the novelty moves the data. A last row adds the ``travel``
extension's bounded rank term instead (``--travel-weight``).

    python experiments/diversity_weights.py runs/mujoco/hopper_held_seed2.zip --level 3 \\
        --json experiments/results/diversity_weights/hopper_held_seed2_level3.json

A run folder stands for its ``model.zip``. It reads one draw of rollouts; training scores a new
draw at every iteration, from the states the phase starts from (reset for a level's own phase, as
here).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np
import torch

from sb3_hlsl import HLSL
from sb3_hlsl.envs import env_descriptor, make_batch_env
from sb3_hlsl.extensions.diversity import behaviour_features, behaviour_novelty, effective_share
from sb3_hlsl.extensions.travel import travel_distance, travel_rank, weighted_mean
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import selection_log_weights
from sb3_hlsl.training.loss import kl_standard_normal


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=pathlib.Path)
    parser.add_argument("--level", type=int, default=3)
    parser.add_argument("--weight", type=float, default=0.3, help="the novelty's weight (diversity.weight)")
    parser.add_argument("--travel-weight", type=float, default=3.0, help="the travel term's weight (travel.weight)")
    parser.add_argument("--seed", type=int, default=0, help="reset seed of the rollouts")
    parser.add_argument("--env", default=None, help="env id (default: the one the model trained on)")
    parser.add_argument("--json", type=pathlib.Path, default=None)
    args = parser.parse_args()

    path = args.model / "model.zip" if args.model.is_dir() else args.model  # a run folder stands for its model
    model = HLSL.load(path)
    env_id = args.env or model.train_env_id
    if env_id is None:
        raise SystemExit(f"{args.model} does not say which env it was trained on: pass --env ID")
    hierarchy, trainer = model.hierarchy, model.trainer
    descriptor = env_descriptor(env_id)
    if descriptor.position_dim is None:
        raise SystemExit(f"{env_id} declares no position: diversity does not apply to it")
    grid = trainer.grid  # (N, latent)
    env = make_batch_env(env_id, len(grid), args.seed, time_limit=False)
    try:
        batch, _ = rollout(hierarchy, args.level, grid, env)
    finally:
        env.close()
    with torch.no_grad():
        mu, logvar = hierarchy.encode(args.level, batch.observations, lengths=batch.lengths)
    kl = kl_standard_normal(mu, logvar).double().numpy()  # (N,)
    lengths = batch.lengths.numpy()
    cap = trainer.settings.length_floor_ratio * hierarchy.horizon(args.level)
    paper = selection_log_weights(kl, lengths, cap)  # (N,)
    candidates = np.isfinite(paper)
    features, window = behaviour_features(batch, candidates, descriptor)  # (N, F): travel over the window, speed
    selections = {"paper": paper}
    for density in ("leave_one_out", "self"):
        novelty = np.zeros(len(paper))
        novelty[candidates] = behaviour_novelty(features[candidates], leave_one_out=density == "leave_one_out")
        selections[f"{args.weight} {density}"] = paper + args.weight * novelty
    travel = travel_distance(batch, candidates, descriptor.behaviour_dims)  # (N,) over the window, as `travel`
    selections[f"travel {args.travel_weight}"] = paper + args.travel_weight * travel_rank(travel, candidates)
    horizon = hierarchy.horizon(args.level)
    survived = (lengths >= horizon).astype(float)
    obs = batch.observations.double().numpy()  # (N, T, obs_dim)
    p = descriptor.position_dim
    final_travel = obs[np.arange(len(grid)), lengths - 1, p] - obs[:, 0, p]  # (N,)
    rows = {}
    for name, lw in selections.items():
        rows[name] = {
            "effective_share": effective_share(lw),
            "survival": weighted_mean(survived, lw),
            "length": weighted_mean(lengths.astype(float), lw),
            "travel_window": weighted_mean(features[:, 0], lw),
            "abs_travel_window": weighted_mean(travel, lw),
            "abs_travel_final": weighted_mean(np.abs(final_travel), lw),
            "kl": weighted_mean(kl, lw),
        }
    print(f"{args.model} level {args.level}: {int(candidates.sum())} of {len(grid)} grid skills have weight; "
          f"window {window} steps (horizon {horizon}); grid survival {survived.mean():.0%}, "
          f"median length {np.median(lengths):.0f}, KL mean {kl.mean():.2f}")
    print(f"{'selection':>18} {'eff. share':>10} {'survival':>9} {'length':>7} {'travel(w)':>10} "
          f"{'|travel(w)|':>11} {'|travel| end':>12} {'KL':>6}")
    for name, r in rows.items():
        print(f"{name:>18} {r['effective_share']:>10.2f} {r['survival']:>9.0%} {r['length']:>7.0f} "
              f"{r['travel_window']:>+10.3f} {r['abs_travel_window']:>11.3f} {r['abs_travel_final']:>12.3f} "
              f"{r['kl']:>6.2f}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        out = {"model": str(args.model), "level": args.level, "weight": args.weight,
               "travel_weight": args.travel_weight, "seed": args.seed,
               "window": window, "candidates": int(candidates.sum()), "grid": len(grid), "rows": rows}
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
