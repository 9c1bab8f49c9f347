"""Retrain one phase of a finished run from the checkpoint before it, with other extensions, and watch the levels above.

A run keeps every phase checkpoint (``checkpoints/phase_XX_levelL.zip``), each a safe point with
the trainer's random streams, so phase N can be trained again from the end of phase N-1 under
another option, paired with the same start: the same model, data streams and env seeds. After
every iteration this prints and records the grid success from reset of every trained level
above the phase's (``CompositionGuard.level_success``: its own env copies and reset seed, so
measuring changes nothing) and the extensions' logged scalars.

The run's own extensions are replaced by the ``--set`` ones (none: the paper's algorithm for
that phase), so that nothing else (the guard's undo, the best phase) acts in the comparison.

    python experiments/retrain_phase.py runs/i23x/recipe_seed0 --phase 7 --set composition_anchor.weight=0 \\
        --json experiments/results/upper_levels/anchor/retrain_recipe_seed0_w0.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from typing import Any

import gymnasium as gym

import sb3_hlsl.envs  # noqa: F401  (registers CartPole-mod)
from sb3_hlsl import HLSL
from sb3_hlsl.extensions import CompositionGuard, extension_from_dict
from sb3_hlsl.runs.overrides import OverrideError, apply_overrides
from sb3_hlsl.training.schedule import top_level_trained


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=pathlib.Path, help="a run folder with checkpoints/phase_XX_levelL.zip")
    parser.add_argument("--phase", type=int, required=True, help="the phase to retrain (>= 1)")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="NAME.FIELD=VALUE",
                        help="an extension field for the retraining, as sb3-hlsl train's --set (repeatable)")
    parser.add_argument("--json", type=pathlib.Path, help="write the per-iteration rows here")
    args = parser.parse_args()
    if args.phase < 1:
        raise SystemExit("--phase must be >= 1: phase 0 has no checkpoint before it")
    before = sorted((args.run / "checkpoints").glob(f"phase_{args.phase - 1:02d}_level*.zip"))
    if not before:
        raise SystemExit(f"no checkpoint of phase {args.phase - 1} in {args.run / 'checkpoints'}")
    model = HLSL.load(before[0], env=gym.make("CartPole-mod"))
    trainer = model.trainer
    if trainer.phase_index != args.phase or trainer.iteration != 0:
        raise SystemExit(f"{before[0]} is not the start of phase {args.phase} (it is at phase {trainer.phase_index})")
    try:
        configs = apply_overrides({"extensions": []}, args.sets)["extensions"]
    except OverrideError as error:
        raise SystemExit(str(error)) from None
    extensions = [extension_from_dict(config) for config in configs]
    for extension in extensions:
        extension.bind(trainer)
    trainer.extensions = extensions
    phase = trainer.schedule[args.phase]
    probe = CompositionGuard()
    top = top_level_trained(trainer.schedule, args.phase)
    above = range(phase.level + 1, top + 1)

    def successes() -> dict[str, float]:
        return {f"level_{lv}_success": probe.level_success(trainer, lv) for lv in above}

    rows: list[dict[str, Any]] = [{"iteration": None, **successes()}]
    print(f"phase {args.phase} (level {phase.level}) start: {rows[0]}", flush=True)
    t0 = time.perf_counter()
    while trainer.phase_index == args.phase:
        record = trainer.run_iteration()
        row = {"iteration": record.iteration, **successes(), **record.extension_scalars,
               "gradient_steps": record.train.gradient_steps, "seconds": round(time.perf_counter() - t0, 1)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "run": str(args.run), "phase": args.phase, "level": phase.level,
            "extensions": [e.config() for e in extensions], "rows": rows,
        }, indent=1) + "\n")


if __name__ == "__main__":
    main()
