"""Where a level's survival from reset is lost: the share of reset starts each probe skill survives.

Issue 23's survival goal is the repertoire probe's ``survival_reset`` (:func:`repertoire_metrics`):
the 4 x 4 percentile grid of :func:`~sb3_hlsl.sampling.selection.latent_grid` (the 1st, 34th, 66th
and 99th percentiles of N(0, 1) per dimension, so 12 of the 16 codes lie on the grid's rim at
+-2.33), each from 40 reset states, argmax actions, the level's full horizon. This prints that
share per probe skill as the 4 x 4 grid (rows: the first latent dimension, low to high), and the
mean over the rim and over the 4 inner codes, on the probe's own reset states (``ProbeConfig``'s
seed 0), so the mean is the report's ``survival_reset``.

    python experiments/skill_survival.py runs/sweep/seed_1 runs/i23/base_seed4/model.zip \\
        --json experiments/results/upper_levels/skill_survival.json

A folder stands for its ``model.zip``; a checkpoint (``checkpoints/phase_XX_levelL.zip``) works too.
``--seed 1000 --starts 20`` measures on other starts than the report's, e.g. to select a phase on.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from sb3_hlsl import HLSL
from sb3_hlsl.evaluation.repertoire import ProbeConfig, probe_survival


def skill_survival(path: pathlib.Path, level: int, config: ProbeConfig, env_id: str | None) -> np.ndarray:
    """(n_points, n_points): the share of the probe's reset starts each probe skill survives."""
    model = HLSL.load(path)
    env_id = env_id or model.train_env_id
    if env_id is None:
        raise SystemExit(f"{path} does not say which env it was trained on (an older save, or an unregistered "
                         "env): pass --env ID")
    survived, _ = probe_survival(model.hierarchy, level, env_id, config.n_points, config.n_starts, config.seed)
    return survived.mean(axis=1).reshape(config.n_points, config.n_points)


def rim_and_inner(share: np.ndarray) -> tuple[float, float]:
    """The mean of a (n, n) per-code grid over its rim (the outer ring) and over its inside."""
    rim = np.concatenate([share[0], share[-1], share[1:-1, 0], share[1:-1, -1]])
    return float(rim.mean()), float(share[1:-1, 1:-1].mean())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+", type=pathlib.Path, help="run folders (their model.zip) or .zip files")
    parser.add_argument("--level", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0, help="reset seed of the probe (0: the report's starts)")
    parser.add_argument("--starts", type=int, default=40, help="reset starts per probe skill (the report: 40)")
    parser.add_argument("--env", default=None, help="the env id; default: the one the model says it trained on")
    parser.add_argument("--json", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)
    config = ProbeConfig(seed=args.seed, n_starts=args.starts)
    if config.n_points < 3:
        raise SystemExit("the probe grid needs >= 3 points per dimension to have an inside")
    results = {}
    for path in args.models:
        zip_path = path / "model.zip" if path.is_dir() else path
        if not zip_path.exists():
            raise SystemExit(f"{zip_path} does not exist: give a run folder with a model.zip, or a .zip")
        share = skill_survival(zip_path, args.level, config, args.env)
        rim, inner = rim_and_inner(share)
        results[str(path)] = {"grid": share.round(4).tolist(), "mean": float(share.mean()),
                              "inner": inner, "rim": rim}
        print(f"{path}  level {args.level}: survival {share.mean():.0%} (inner {inner:.0%}, rim {rim:.0%})")
        for row in share:
            print("    " + "  ".join(f"{x:4.0%}" for x in row))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"level": args.level, "n_starts": config.n_starts, "seed": config.seed,
                                         "models": results}, indent=1) + "\n")


if __name__ == "__main__":
    main()
