"""Skill-repertoire metrics (issue 12) of saved models, one row per model and level, against the issue's goals.

::

    python experiments/bench_repertoire.py runs/bench_seeds/seed_*/model.zip \\
        --json experiments/results/repertoire/default_seeds0-3.json

Each model is measured with :func:`sb3_hlsl.evaluation.repertoire.repertoire_metrics` and every
default (4 x 4 probe grid x 40 random reset states, warm states, a 9 x 9 grid of the wrapper's
box for steadiness), the same numbers ``sb3-hlsl report`` writes to metrics.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

from sb3_hlsl import HLSL
from sb3_hlsl.evaluation.repertoire import ProbeConfig, repertoire_metrics

#: issue 12's goals: (key, comparison, threshold, levels it applies to)
GOALS = (
    ("n_eff", ">=", 8.0, (2, 3)),
    ("mu_var_0", ">=", 0.25, (1, 2, 3)),
    ("mu_var_1", ">=", 0.25, (1, 2, 3)),
    ("hold_still_best", ">=", 0.80, (2,)),
    ("cruise_-1.0", ">=", 0.60, (3,)),
    ("cruise_+1.0", ">=", 0.60, (3,)),
    ("survival_reset", ">=", 0.95, (3,)),
    ("survival_warm", ">=", 0.90, (3,)),
    ("chain_length", ">=", 950.0, (2, 3)),
    ("consistency", "<=", 1 / 3, (3,)),
)
COLUMNS = ("n_eff", "n_eff_chance", "mu_var_0", "mu_var_1", "sigma_mean_0", "sigma_mean_1", "survival_reset",
           "survival_warm", "chain_length", "consistency", "travel_within_sd", "travel_between_sd", "hold_still_best",
           "cruise_-1.0", "cruise_+1.0")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+")
    parser.add_argument("--env", default=None, help="the env id; default: the one each model says it trained on")
    parser.add_argument("--seed", type=int, default=0, help="seed of the reset states and folds")
    parser.add_argument("--latent-scale", type=float, default=None,
                        help="z = scale * action for the warm-up, still-grid and chained skills (default: "
                             "SkillWrapper's 2.326)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    rows = []
    for path in args.models:
        model = HLSL.load(path)
        env_id = args.env or model.train_env_id
        if env_id is None:
            raise SystemExit(f"{path} does not say which env it was trained on (an older save): pass --env ID")
        for level in range(1, model.n_levels + 1):
            started = time.perf_counter()
            scale = {} if args.latent_scale is None else {"latent_scale": args.latent_scale}
            config = ProbeConfig(seed=args.seed, **scale)
            values = repertoire_metrics(model.hierarchy, level, env_id, config).to_dict()
            values["seconds"] = time.perf_counter() - started
            rows.append({"model": path, **values, "level": level})
    print("| model | level | " + " | ".join(COLUMNS) + " | s |")
    print("|---|---:|" + "---:|" * (len(COLUMNS) + 1))
    for row in rows:
        cells = [f"{row[k]:.3g}" if row.get(k) is not None else "-" for k in COLUMNS]
        print(f"| {row['model']} | {row['level']} | " + " | ".join(cells) + f" | {row['seconds']:.1f} |")
    print("\ngoals (issue 12), per model:")
    for path in args.models:
        missed = []
        for key, op, threshold, levels in GOALS:
            for row in (r for r in rows if r["model"] == path and r["level"] in levels):
                value = row.get(key)
                ok = value is not None and (value >= threshold if op == ">=" else value <= threshold)
                if not ok:
                    missed.append(f"L{row['level']} {key} {value if value is None else round(value, 3)}")
        print(f"  {path}: {'all met' if not missed else 'missed: ' + ', '.join(missed)}")
    if args.json:
        pathlib.Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
