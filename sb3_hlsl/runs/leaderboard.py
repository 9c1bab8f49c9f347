"""The leaderboard of a multi-seed run: one record per seed, best first.

Each seed's folder gets a ``result.json`` (written by the driver from what the worker reported,
or from how the worker died); the leaderboard is rebuilt from those files and the seeds'
``metrics.json``, so it is always what the folders hold, including seeds of an earlier run that
a ``--resume`` did not need to touch.
"""

from __future__ import annotations

import json
import math
import pathlib
from dataclasses import asdict, dataclass, field
from typing import Any

from sb3_hlsl.evaluation.report import aligned_table
from sb3_hlsl.evaluation.score import DEFAULT_SELECT, SCORE_FORMULA, metric_value
from sb3_hlsl.runs.folder import atomic_write

__all__ = ["RESULT_FILE", "Leaderboard", "SeedRecord", "seed_folder_name"]

RESULT_FILE = "result.json"
#: the per-level numbers a leaderboard row shows
_ROW_KEYS = ("success_rate", "median_length", "travel_range", "travel_std")


def seed_folder_name(seed: int) -> str:
    return f"seed_{seed}"


@dataclass
class SeedRecord:
    """One seed of a sweep.

    :param seed: the seed.
    :param status: ``done``, ``failed``, ``interrupted`` or ``not run``.
    :param value: what the sweep ranks by (``select``; higher is better); None unless done.
    :param score: the selection score (:func:`~sb3_hlsl.evaluation.score.selection_score`); None unless done.
    :param levels: per level, the report numbers a row shows (success_rate, median_length, travel_*).
    :param env_steps: primitive env steps sampled in training (all attempts).
    :param wall_seconds: wall time of the last attempt.
    :param start_phase: the phase the last attempt started at (0: from scratch; > 0: resumed).
    :param phases_run: phases the last attempt trained.
    :param n_phases: phases of the schedule.
    :param error: why the seed did not finish (one line), if it did not.
    :param attempts: every attempt, oldest first (status, start_phase, phases_run, wall_seconds, error).
    :param folder: the seed's run folder, relative to the sweep's folder.
    """

    seed: int
    status: str = "not run"
    value: float | None = None
    score: float | None = None
    levels: dict[str, dict[str, Any]] = field(default_factory=dict)
    env_steps: int = 0
    wall_seconds: float = 0.0
    start_phase: int = 0
    phases_run: int = 0
    n_phases: int = 0
    error: str | None = None
    attempts: list[dict[str, Any]] = field(default_factory=list)
    folder: str = ""

    @property
    def done(self) -> bool:
        return self.status == "done"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_folder(cls, folder: pathlib.Path, seed: int, select: str = DEFAULT_SELECT) -> SeedRecord:
        """The record of the seed whose run folder is ``folder`` (``not run`` if it has no result.json)."""
        record = cls(seed=seed, folder=folder.name)
        path = folder / RESULT_FILE
        if not path.is_file():
            return record
        data = json.loads(path.read_text())
        for key in ("status", "env_steps", "wall_seconds", "start_phase", "phases_run", "n_phases", "error",
                    "attempts"):
            if key in data:
                setattr(record, key, data[key])
        metrics_path = folder / "metrics.json"
        if record.done and metrics_path.is_file() and (folder / "model.zip").is_file():
            metrics = json.loads(metrics_path.read_text())
            record.score = metrics.get("selection_score")
            record.value = metric_value(metrics, select)
            record.levels = {
                f"level_{level}": {k: metrics[f"level_{level}"].get(k) for k in _ROW_KEYS}
                for level in range(1, int(metrics["n_levels"]) + 1)
            }
        elif record.done:  # the files a finished seed must have are gone: it has to run again
            record.status, record.error = "failed", "model.zip or metrics.json is missing from the seed's folder"
        return record


class Leaderboard(list[SeedRecord]):
    """The seeds of a sweep, best first: finished seeds by ``select`` (ties: the lower seed), then the rest.

    A list of :class:`SeedRecord`; ``best`` is the top finished one.
    """

    def __init__(self, records: list[SeedRecord], select: str = DEFAULT_SELECT) -> None:
        def key(r: SeedRecord) -> tuple[int, float, int]:
            ranked = r.done and r.value is not None and math.isfinite(r.value)
            return (0, -float(r.value), r.seed) if ranked else (1, 0.0, r.seed)  # type: ignore[arg-type]

        super().__init__(sorted(records, key=key))
        self.select = select

    @property
    def records(self) -> list[SeedRecord]:
        return list(self)

    @property
    def best(self) -> SeedRecord | None:
        top = self[0] if self else None
        return top if top is not None and top.done and top.value is not None else None

    @property
    def failed(self) -> list[SeedRecord]:
        """Seeds that did not finish (failed, interrupted or not run)."""
        return [r for r in self if not r.done]

    def to_dict(self) -> dict[str, Any]:
        best = self.best
        return {
            "select": self.select,
            "score": SCORE_FORMULA,
            "best_seed": None if best is None else best.seed,
            "seeds": [r.to_dict() for r in self],
        }

    def markdown_table(self) -> str:
        """One row per seed, best first (aligned, so it reads on a terminal too)."""
        n_levels = max((len(r.levels) for r in self), default=0)
        header = ["rank", "seed", "status", self.select if self.select != DEFAULT_SELECT else "score"]
        if self.select != DEFAULT_SELECT:
            header.append("score")
        for level in range(1, n_levels + 1):
            header += [f"L{level} success"]
        if n_levels:
            header += [f"L{n_levels} median len", f"L{n_levels} travel range", f"L{n_levels} travel std"]
        header += ["env steps", "wall", "note"]
        rows = []
        for rank, r in enumerate(self, 1):
            row = [str(rank) if r.done else "-", str(r.seed), r.status, _num(r.value)]
            if self.select != DEFAULT_SELECT:
                row.append(_num(r.score))
            for level in range(1, n_levels + 1):
                rate = r.levels.get(f"level_{level}", {}).get("success_rate")
                row.append("-" if rate is None else f"{float(rate):.1%}")
            if n_levels:
                top = r.levels.get(f"level_{n_levels}", {})
                row += [_num(top.get("median_length")), _num(top.get("travel_range")), _num(top.get("travel_std"))]
            note = r.error or (f"resumed at phase {r.start_phase + 1}/{r.n_phases}" if r.start_phase else "")
            row += [f"{r.env_steps:,}", f"{r.wall_seconds / 60:.1f} min" if r.wall_seconds else "-", note]
            rows.append(row)
        return aligned_table(header, rows)

    def write(self, out: pathlib.Path) -> None:
        """``leaderboard.json``, ``leaderboard.md`` and ``best/`` (a copy of the winner's model and metrics)."""
        atomic_write(out / "leaderboard.json", json.dumps(self.to_dict(), indent=2) + "\n")
        best = self.best
        lines = [
            "# HLSL seeds",
            "",
            f"Ranked by `{self.select}` (higher is better). The score: {SCORE_FORMULA}.",
            "",
            self.markdown_table(),
            "",
            f"Best: seed {best.seed}, copied to `best/model.zip`." if best else "No seed finished: no best model.",
            "",
        ]
        atomic_write(out / "leaderboard.md", "\n".join(lines))
        if best is not None:
            source = out / best.folder
            target = out / "best"
            target.mkdir(exist_ok=True)
            for name in ("model.zip", "metrics.json", "run.json"):
                if (source / name).is_file():
                    atomic_write(target / name, (source / name).read_bytes())
            atomic_write(target / "SEED", f"{best.seed}\n")


def _num(value: Any) -> str:
    if value is None:
        return "-"
    value = float(value)
    return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"
