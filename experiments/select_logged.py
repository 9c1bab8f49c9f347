"""Re-select a trained run's phase from what ``best_phase`` logged, under another selection rule.

A run trained with ``best_phase`` (``survival=True``) logs, at the end of every phase it scores,
``extensions/best_phase/score`` (the planner's score times the top level's survival) and
``extensions/best_phase/survival`` to TensorBoard, beside ``train/phase``. Every phase checkpoint
is kept (``checkpoints/phase_XX_levelL.zip``), so another rule can be tried on the same training
runs without training again:

- ``product``: the largest logged score, later phase on ties: the run's own choice (a check that
  this script reads the logs as the run did);
- ``floor=F``: a phase whose survival is >= F beats every phase below it; within each class the
  largest logged score wins (``best_phase.survival_floor``'s rule).

With ``--expressivity`` (``phase_expressivity.py`` JSONs of the same runs' phase checkpoints,
measured on other reset seeds than the yardstick's 0-2, e.g. ``--seed 1000 --episodes 3``) the
planner part of every phase's score is recomputed from them (the logged survival stays): would
``best_phase.episodes=3`` have chosen better than one episode?

For each run and rule it writes the chosen checkpoint's report (``sb3-hlsl report``: the yardstick
on reset seeds 0-2, the repertoire, survival) to ``OUT/<rule>/<run name>/``, beside the run's
``run.json`` and ``result.json``; ``experiments/upper_levels.py`` then tables it. Where a rule
picks the phase the run ended with, the run's own ``metrics.json`` is copied instead. A run that
ended on an earlier phase than its last wrote the chosen weights into the last phase's checkpoint
(``best_phase`` loads them before it is saved), so its last phase is no candidate here.

    python experiments/select_logged.py runs/i23x/divfb_seed* --rules product floor=0.95 \\
        --out runs/i23x/selected_divfb --json experiments/results/upper_levels/xeon/select_divfb.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any

from select_phase import write_report


def logged_phases(run: pathlib.Path) -> list[dict[str, float]]:
    """``[{phase, score, survival}]`` of every phase ``best_phase`` scored, from the run's TensorBoard events."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = sorted((run / "tb").rglob("events.out.tfevents.*"))
    if not events:
        raise SystemExit(f"{run}: no TensorBoard events under {run / 'tb'}")
    by_step: dict[int, dict[str, float]] = {}
    for path in events:
        acc = EventAccumulator(str(path), size_guidance={"scalars": 0})
        acc.Reload()
        tags = acc.Tags()["scalars"]
        for tag, key in (("train/phase", "phase"), ("extensions/best_phase/score", "score"),
                         ("extensions/best_phase/survival", "survival")):
            if tag in tags:
                for event in acc.Scalars(tag):
                    by_step.setdefault(event.step, {})[key] = float(event.value)
    rows = [row for _, row in sorted(by_step.items()) if "score" in row and "phase" in row]
    if not rows:
        raise SystemExit(f"{run}: its TensorBoard logs have no best_phase score: train it with best_phase")
    if any("survival" not in row for row in rows):
        raise SystemExit(f"{run}: best_phase logged no survival: train it with best_phase.survival=true")
    return [{"phase": int(r["phase"]), "score": r["score"], "survival": r["survival"]} for r in rows]


def rescored(rows: list[dict[str, float]], run: pathlib.Path, measured: dict[str, list[dict[str, Any]]]
             ) -> list[dict[str, float]]:
    """``rows`` with each score recomputed from ``phase_expressivity.py``'s shares times the logged survival."""
    from sb3_hlsl.extensions.best_phase import selection_score

    found = {r["phase"]: r["shares"] for key, phases in measured.items()
             if pathlib.Path(key).resolve() == run.resolve() for r in phases}
    missing = [r["phase"] for r in rows if r["phase"] not in found]
    if missing:
        raise SystemExit(f"{run}: the --expressivity files lack phases {missing}")
    return [{**r, "score": selection_score(found[r["phase"]], r["survival"])} for r in rows]


def choose(rows: list[dict[str, float]], rule: str) -> dict[str, float]:
    """The phase row a rule picks (the later phase on ties, as ``best_phase``)."""
    if rule == "product":
        def key(r: dict[str, float]) -> tuple[float, ...]:
            return (r["score"], r["phase"])
    elif rule.startswith("floor="):
        floor = float(rule.partition("=")[2])

        def key(r: dict[str, float]) -> tuple[float, ...]:
            return (float(r["survival"] >= floor), r["score"], r["phase"])
    else:
        raise SystemExit(f"unknown rule {rule!r}: use product or floor=F (e.g. floor=0.95)")
    return max(rows, key=key)


def checkpoint_of(run: pathlib.Path, phase: int) -> pathlib.Path:
    found = sorted((run / "checkpoints").glob(f"phase_{phase:02d}_level*.zip"))
    if len(found) != 1:
        raise SystemExit(f"{run}: expected one checkpoint of phase {phase}, found {[p.name for p in found]}")
    return found[0]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=pathlib.Path, help="run folders of sb3-hlsl train with best_phase")
    parser.add_argument("--rules", nargs="+", default=["product", "floor=0.95"])
    parser.add_argument("--out", required=True, type=pathlib.Path)
    parser.add_argument("--json", type=pathlib.Path, default=None)
    parser.add_argument("--expressivity", nargs="+", default=[],
                        help="phase_expressivity.py JSONs (not on reset seeds 0-2): the planner part of the score")
    args = parser.parse_args(argv)
    measured: dict[str, list[dict[str, Any]]] = {}
    for path in args.expressivity:
        data = json.loads(pathlib.Path(path).read_text())
        if data.get("seed", 0) < 3:
            raise SystemExit(f"{path} was measured on the yardstick's reset seeds (0-2): measure on others")
        measured.update(data["runs"])
    summary: dict[str, Any] = {"rules": args.rules, "expressivity": args.expressivity, "runs": {}}
    for run in args.runs:
        logged = logged_phases(run)
        own_choice = choose(logged, "product")["phase"]  # the phase the run ended with
        if own_choice != logged[-1]["phase"]:
            # best_phase loaded the chosen weights at the end of the last phase, before its checkpoint
            # was written: that checkpoint holds another phase's weights and cannot stand for its own
            print(f"{run.name}: ended on phase {own_choice}; its last phase {logged[-1]['phase']} is no candidate "
                  "(its checkpoint holds the chosen weights)", flush=True)
            logged = logged[:-1]
        rows = rescored(logged, run, measured) if measured else logged
        entry: dict[str, Any] = {"phases": rows, "chosen": {}}
        for rule in args.rules:
            row = choose(rows, rule)
            target = args.out / rule.replace("=", "") / run.name
            ended_with_it = row["phase"] == own_choice and (run / "metrics.json").exists()
            write_report(run, None if ended_with_it else checkpoint_of(run, int(row["phase"])), target)
            entry["chosen"][rule] = {**row, "report": str(target)}
            print(f"{run.name} {rule}: phase {row['phase']} (score {row['score']:.3f}, survival "
                  f"{row['survival']:.3f})", flush=True)
        summary["runs"][str(run)] = entry
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
