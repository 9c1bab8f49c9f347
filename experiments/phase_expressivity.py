"""When do the upper levels lose (or never gain) their expressivity? The yardstick at every phase checkpoint.

``sb3-hlsl train`` saves ``checkpoints/phase_XX_levelL.zip`` after every phase. For each run folder
this loads every phase checkpoint and measures, for every level trained so far, the grid success
from reset (the trainer's own diagnostic, recomputed here on fixed starts) and the planner's skill
expressivity (:func:`sb3_hlsl.planning.skill_expressivity`, one episode per task, as
``HLSL(log_expressivity=True)`` logs it), so a level that dies can be dated to the phase that
killed it.

    python experiments/phase_expressivity.py runs/sweep/seed_{0,1,2,3} runs/i23/base_seed4 \\
        --json experiments/results/upper_levels/phase_expressivity_default.json

Prints one line per run and phase: the phase's level and, per level, hold / +10 / -10 shares.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
import sys
import time
from typing import Any


def main(argv: list[str] | None = None) -> None:
    import torch

    torch.set_num_threads(1)
    from sb3_hlsl import HLSL
    from sb3_hlsl.planning import skill_expressivity

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="run folders (each with checkpoints/phase_XX_levelL.zip)")
    parser.add_argument("--tasks", nargs="+", default=["hold", "goto+10", "goto-10"])
    parser.add_argument("--episodes", type=int, default=1, help="planner episodes per task (reset seeds SEED..)")
    parser.add_argument("--seed", type=int, default=0, help="first reset seed (the report's yardstick uses 0, 1, 2)")
    parser.add_argument("--from-phase", type=int, default=0, help="skip the phase checkpoints before this one")
    parser.add_argument("--min-level", type=int, default=1, help="measure levels from this one up")
    parser.add_argument("--json", required=True)
    args = parser.parse_args(argv)
    out: dict[str, Any] = {"command": " ".join(["python", *sys.argv]), "episodes": args.episodes,
                           "seed": args.seed, "runs": {}}
    primitive: dict[str, float] | None = None
    for run in args.runs:
        phases = sorted(pathlib.Path(run, "checkpoints").glob("phase_*_level*.zip"))
        if not phases:
            raise SystemExit(f"{run}: no checkpoints/phase_XX_levelL.zip (train with sb3-hlsl train)")
        rows = []
        top = 1
        for path in phases:
            match = re.match(r"phase_(\d+)_level(\d+)\.zip", path.name)
            assert match is not None
            phase, level = int(match.group(1)), int(match.group(2))
            top = max(top, level)
            if phase < args.from_phase:
                continue
            model = HLSL.load(path, device="cpu")
            start = time.perf_counter()
            levels = range(args.min_level, top + 1)
            measured = skill_expressivity(model, levels=levels, tasks=args.tasks, n_episodes=args.episodes,
                                          seed=args.seed, primitive_returns=primitive)
            if primitive is None:
                primitive = {t: measured["tasks"][t]["primitive_return"] for t in args.tasks}
            shares = {str(lv): measured["levels"][str(lv)] for lv in levels}
            rows.append({"phase": phase, "level": level, "shares": shares,
                         "seconds": round(time.perf_counter() - start, 1)})
            cells = "  ".join(
                f"L{lv} " + "/".join("-" if (x := shares[str(lv)][t]) is None else f"{x:.0%}" for t in args.tasks)
                for lv in levels if lv >= 2
            )
            print(f"{run} phase {phase:2d} (L{level}): {cells}", flush=True)
        out["runs"][run] = rows
        pathlib.Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
