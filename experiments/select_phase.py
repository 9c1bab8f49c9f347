"""Within-run selection: would keeping the best phase checkpoint, instead of the last, end the lottery?

Reads a JSON of :mod:`phase_expressivity` measured on reset seeds the report does not use (e.g.
``--seed 1000``), scores every phase checkpoint by the mean over levels >= 2 and tasks of its
expressivity shares (each capped at 1, so one task cannot buy another), picks the best per run
(the later phase on ties), and writes the report of the chosen checkpoint (``sb3-hlsl report``:
the yardstick on reset seeds 0-2, the repertoire, survival) into ``OUT/<run name>/``, beside a
copy of the run's ``run.json`` and ``result.json``. ``experiments/upper_levels.py`` then tables it.

    python experiments/phase_expressivity.py runs/sweep/seed_* --seed 1000 --from-phase 6 \\
        --min-level 2 --json experiments/results/upper_levels/selection_default.json
    python experiments/select_phase.py experiments/results/upper_levels/selection_default.json \\
        --out runs/i23/selected_default

With ``--survival`` (a ``skill_survival.py --seed 1000`` JSON of the same checkpoints) a phase's
score is multiplied by its top level's survival from reset on those starts.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
import shutil
import subprocess
from typing import Any


def phase_score(shares: dict[str, dict[str, float | None]], survival: float | None = None) -> float:
    """``best_phase``'s score of one phase (:func:`sb3_hlsl.extensions.best_phase.selection_score`)."""
    from sb3_hlsl.extensions.best_phase import selection_score

    return selection_score(shares, survival)


def survival_by_phase(paths: list[str]) -> dict[tuple[str, int], float]:
    """``(run folder, phase) -> survival`` from ``skill_survival.py`` JSONs of phase checkpoints."""
    out = {}
    for path in paths:
        data = json.loads(pathlib.Path(path).read_text())
        if data.get("seed", 0) == 0:
            raise SystemExit(f"{path} was measured on the report's own probe starts (seed 0): select on others "
                             "(skill_survival.py --seed 1000)")
        for model, row in data["models"].items():
            checkpoint = pathlib.Path(model)
            match = re.fullmatch(r"phase_(\d+)_level\d+\.zip", checkpoint.name)
            if match is None:
                raise SystemExit(f"{path}: {model} is not a phase checkpoint (checkpoints/phase_XX_levelL.zip)")
            out[(str(checkpoint.parent.parent), int(match.group(1)))] = float(row["mean"])
    return out


def read_selection(paths: list[str], runs: list[str] | None) -> dict[str, list[dict[str, Any]]]:
    """The phase rows of every run in the ``phase_expressivity.py`` JSONs (only ``runs``, in that order, if given)."""
    found: dict[str, list[dict[str, Any]]] = {}
    for path in paths:
        data = json.loads(pathlib.Path(path).read_text())
        if data.get("seed", 0) < 3:
            raise SystemExit(f"{path} was measured on reset seeds {data.get('seed', 0)}..: the report's "
                             "yardstick uses 0-2, so select on others (phase_expressivity.py --seed 1000)")
        found.update(data["runs"])
    if runs is None:
        return found
    missing = [run for run in runs if run not in found]
    if missing:
        raise SystemExit(f"no selection measurement of {', '.join(missing)} in {', '.join(paths)}")
    return {run: found[run] for run in runs}


def phase_survival(survival: dict[tuple[str, int], float], run: str, phase: int) -> float | None:
    """The phase's survival, None without a ``--survival`` file; a phase the file lacks stops the script."""
    if not survival:
        return None
    if (run, phase) not in survival:
        raise SystemExit(f"the --survival file has no survival of {run}'s phase {phase}")
    return survival[(run, phase)]


def write_report(run: pathlib.Path, checkpoint: pathlib.Path | None, target: pathlib.Path) -> None:
    """``sb3-hlsl report`` of ``checkpoint`` into ``target``, beside the run's ``run.json`` and ``result.json``.

    ``checkpoint=None``: the run ended with the chosen weights, so its own ``metrics.json`` is that report.
    """
    target.mkdir(parents=True, exist_ok=True)
    for file in ("run.json", "result.json"):
        if (run / file).exists():
            shutil.copy(run / file, target / file)
    if checkpoint is None:
        shutil.copy(run / "metrics.json", target / "metrics.json")
    else:
        subprocess.run(["sb3-hlsl", "report", str(checkpoint), "--out", str(target), "--no-images"], check=True,
                       stdout=subprocess.DEVNULL)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("selection", nargs="+",
                        help="phase_expressivity.py JSONs, measured on other reset seeds than 0-2")
    parser.add_argument("--runs", nargs="+", default=None, help="only these runs of the JSONs (run folders)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--min-phase", type=int, default=0, help="candidates: phases from this one on")
    parser.add_argument("--survival", nargs="+", default=[],
                        help="skill_survival.py JSON of the phase checkpoints (top level, other starts than the "
                             "report's): the score is multiplied by the phase's survival")
    args = parser.parse_args(argv)
    survival = survival_by_phase(args.survival)
    selection = read_selection(args.selection, args.runs)
    out = pathlib.Path(args.out)
    chosen: dict[str, Any] = {"selection": args.selection, "survival": args.survival, "runs": {}}
    for run, rows in selection.items():
        candidates = [r for r in rows if r["phase"] >= args.min_phase and any(int(lv) >= 3 for lv in r["shares"])]
        if not candidates:
            raise SystemExit(f"{run}: no phase checkpoint with level 3 trained from phase {args.min_phase} on")
        scored = [(phase_score(r["shares"], phase_survival(survival, run, r["phase"])), r["phase"], r["level"])
                  for r in candidates]
        score, phase, level = max(scored)
        final_score = phase_score(candidates[-1]["shares"], phase_survival(survival, run, candidates[-1]["phase"]))
        target = out / pathlib.Path(run).name
        write_report(pathlib.Path(run), pathlib.Path(run, "checkpoints", f"phase_{phase:02d}_level{level}.zip"),
                     target)
        chosen["runs"][run] = {"phase": phase, "level": level, "score": score, "final_score": final_score,
                               "scores": {str(p): s for s, p, _ in scored}, "report": str(target)}
        print(f"{run}: phase {phase} (score {score:.2f}; last phase {candidates[-1]['phase']}: {final_score:.2f})",
              flush=True)
    (out / "selected.json").write_text(json.dumps(chosen, indent=1))
    print(score_table(selection) if not survival else "")


def score_table(runs: dict[str, list[dict[str, Any]]]) -> str:
    """Markdown: the selection score of every phase checkpoint (rows) of every run (columns)."""
    phases = sorted({r["phase"] for rows in runs.values() for r in rows})
    head = "| phase (level) | " + " | ".join(pathlib.Path(run).name for run in runs) + " |"
    lines = [head, "|---|" + "---:|" * len(runs)]
    for phase in phases:
        cells, level = [], None
        for rows in runs.values():
            row = next((r for r in rows if r["phase"] == phase), None)
            level = row["level"] if row else level
            cells.append("-" if row is None else f"{phase_score(row['shares']):.2f}")
        lines.append(f"| {phase} (L{level}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
