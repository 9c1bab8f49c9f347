"""Do level-3 skills fall by the level-2 codes they pick? Survival and expressivity with those codes bounded.

Issue 23's level-3 survival from reset is lost on the probe grid's rim (docs/upper-levels.md,
"Where level-3 survival is lost"). A level-3 skill acts only through the level-2 codes its
decoder picks (``code_scale * tanh``, up to +-2.5 per dimension), and level 2's own rim codes
are where level 2 is weakest. This measures, on finished models, without retraining:

1. the level-2 codes level 3 picks on the repertoire probe's rollouts (the report's 16 codes x 40
   reset starts), for the rollouts that survive and for those that fall: the share of picks with a
   coordinate beyond ``--edge`` (default 2.0), and the largest coordinate per pick;
2. level-3 survival (probe, rim and inner codes) and level-3 expressivity (the planner on the
   report's tasks, 3 episodes as in the report) with the picked codes clipped to ``[-b, b]`` per
   dimension, for each ``--bounds`` value b (``none``: the model as trained).

If clipping raised survival without costing expressivity, bounding level 3's output would be a
training option worth a sweep; if not, the falls come from elsewhere.

    python experiments/code_bound.py runs/i24/divfb_seed1 runs/i24/divfb_seed3 \\
        --json experiments/results/upper_levels/code_bound.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from typing import Any

import numpy as np
import torch
from skill_survival import rim_and_inner

from sb3_hlsl import HLSL
from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.evaluation.repertoire import ProbeConfig, probe_survival
from sb3_hlsl.planning.expressivity import skill_expressivity
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid

LEVEL = 3


def bound_level(model: HLSL, level: int, bound: float | None) -> None:
    """Clip the codes ``level``'s decoder picks for the level below to ``[-bound, bound]`` (None: as trained)."""
    decoder = model.hierarchy.levels[level - 1].decoder
    decoder.__dict__.pop("forward", None)  # back to the class's forward
    if bound is not None:
        trained = decoder.forward
        decoder.forward = lambda obs, z: trained(obs, z).clamp(-bound, bound)


def probe_rollouts(
    model: HLSL, env_id: str, config: ProbeConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The probe's level-3 rollouts: survived (K, n_starts), picks (B, periods, latent), their valid mask, lengths."""
    hierarchy = model.hierarchy
    grid = latent_grid(config.n_points, hierarchy.latent_dim)  # (K, latent)
    codes = torch.from_numpy(np.repeat(grid, config.n_starts, axis=0))  # (K * n_starts, latent)
    env = make_batch_env(env_id, len(codes), config.seed, time_limit=False)
    try:
        batch, picked = rollout(hierarchy, LEVEL, codes, env, record_codes=True)
    finally:
        env.close()
    assert batch.terminated is not None
    period = hierarchy.sub_skill_period(LEVEL)  # env steps a level-2 pick is held (49)
    picks = picked[LEVEL - 1].numpy()  # (B, T, latent): the level-2 code in force at each step
    starts = picks[:, ::period]  # (B, periods, latent)
    lengths = batch.lengths.numpy()
    valid = np.arange(starts.shape[1])[None, :] * period < lengths[:, None]  # (B, periods): pick was made
    survived = ~batch.terminated.numpy().reshape(len(grid), config.n_starts)
    return survived, starts, valid, lengths


def pick_stats(
    survived: np.ndarray, picks: np.ndarray, valid: np.ndarray, lengths: np.ndarray, period: int, edge: float
) -> dict[str, Any]:
    """How far out level 3's level-2 picks lie, in the rollouts that survive and in those that fall, and when they fall.

    ``fall_pick``: how many level-2 picks a falling rollout had made (1 = it fell inside its first
    pick); ``fall_since_pick``: the steps between its last pick and the fall (0 .. period - 1): falls
    bunched at small values would be falls at the switch from one level-2 skill to the next.
    """
    reach = np.abs(picks).max(axis=-1)  # (B, periods): the largest coordinate of each pick
    alive = survived.reshape(-1)
    out: dict[str, Any] = {}
    for name, rows in (("survived", alive), ("fell", ~alive)):
        r = reach[rows][valid[rows]]
        out[name] = {"rollouts": int(rows.sum()), "picks": int(r.size),
                     "share_beyond_edge": float(np.mean(r > edge)) if r.size else None,
                     "median_reach": float(np.median(r)) if r.size else None}
    fell = lengths[~alive]
    if fell.size:
        since = (fell - 1) % period  # the last valid step's offset inside its pick
        out["fell"]["fall_pick"] = np.bincount((fell - 1) // period + 1).tolist()
        out["fell"]["fall_since_pick_quartiles"] = [float(q) for q in np.percentile(since, [25, 50, 75])]
        out["fell"]["share_within_7_steps_of_a_pick"] = float(np.mean(since < 7))
    return out


def survival_split(survived: np.ndarray, n_points: int) -> dict[str, float]:
    share = survived.mean(axis=1).reshape(n_points, n_points)
    rim, inner = rim_and_inner(share)
    return {"survival": float(share.mean()), "inner": inner, "rim": rim}


def measure(path: pathlib.Path, bounds: list[float | None], edge: float, config: ProbeConfig) -> dict[str, Any]:
    model = HLSL.load(path)
    env_id = model.train_env_id
    if env_id is None:
        raise SystemExit(f"{path} does not say which env it was trained on")
    survived, picks, valid, lengths = probe_rollouts(model, env_id, config)
    period = model.hierarchy.sub_skill_period(LEVEL)
    result: dict[str, Any] = {"picks": pick_stats(survived, picks, valid, lengths, period, edge), "bounds": {}}
    primitive_returns: dict[str, float] | None = None
    for bound in bounds:
        start = time.perf_counter()
        bound_level(model, LEVEL, bound)
        survived_b, _ = probe_survival(model.hierarchy, LEVEL, env_id, config.n_points, config.n_starts, config.seed)
        expr = skill_expressivity(model, levels=[LEVEL], n_episodes=3, primitive_returns=primitive_returns)
        primitive_returns = {name: t["primitive_return"] for name, t in expr["tasks"].items()}
        row = {**survival_split(survived_b, config.n_points), **expr["levels"][str(LEVEL)],
               "seconds": round(time.perf_counter() - start, 1)}
        result["bounds"]["none" if bound is None else str(bound)] = row
        print(f"{path} bound {bound}: " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                                                      for k, v in row.items()), flush=True)
    bound_level(model, LEVEL, None)
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+", type=pathlib.Path, help="run folders (their model.zip) or .zip files")
    parser.add_argument("--bounds", default="none,2.0,1.5", help="comma-separated clip bounds; none = as trained")
    parser.add_argument("--edge", type=float, default=2.0, help="a pick 'beyond the edge' has a coordinate above this")
    parser.add_argument("--json", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)
    bounds = [None if b.strip() == "none" else float(b) for b in args.bounds.split(",")]
    config = ProbeConfig()
    results = {}
    for path in args.models:
        zip_path = path / "model.zip" if path.is_dir() else path
        if not zip_path.exists():
            raise SystemExit(f"{zip_path} does not exist: give a run folder with a model.zip, or a .zip")
        results[str(path)] = measure(zip_path, bounds, args.edge, config)
        print(json.dumps(results[str(path)]["picks"]), flush=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
