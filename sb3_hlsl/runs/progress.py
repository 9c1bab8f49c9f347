"""What a sweep shows while it runs: one progress bar or line per seed, plus how many seeds have finished.

``bars`` (a terminal with tqdm): a bar per seed over its iterations, labelled with the phase, the
level and the env steps, and an overall bar over the seeds. ``lines`` (logs, CI, no tqdm): a line
whenever a seed starts, finishes a phase or ends. ``none``: silence.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any, TextIO

__all__ = ["PROGRESS_MODES", "SweepProgress"]

PROGRESS_MODES = ("bars", "lines", "none")


@dataclass
class _SeedState:
    status: str = "queued"
    phase: int = 0
    n_phases: int = 0
    level: int = 0
    env_steps: int = 0
    iterations_done: int = 0
    iterations_total: int = 0


def _steps(n: int) -> str:
    return f"{n / 1e6:.1f}M" if n >= 100_000 else f"{n:,}"


class SweepProgress:
    """Receives the workers' messages and results (``on_message``, ``on_result``) and shows them."""

    def __init__(self, seeds: list[int], mode: str = "lines", stream: TextIO | None = None,
                 finished: int = 0, total: int | None = None) -> None:
        if mode not in PROGRESS_MODES:
            raise ValueError(f"progress must be one of {', '.join(PROGRESS_MODES)}, got {mode!r}")
        self.mode = mode
        self.stream = stream or sys.stdout
        self.states = {seed: _SeedState() for seed in seeds}
        self.finished = finished
        self.total = len(seeds) + finished if total is None else total
        self.bars: dict[int, Any] = {}
        self.overall: Any = None
        if mode == "bars":
            from tqdm import tqdm

            for position, seed in enumerate(seeds):
                self.bars[seed] = tqdm(total=1, desc=f"seed {seed}", position=position, unit="it", leave=True,
                                       dynamic_ncols=True)
            self.overall = tqdm(total=self.total, initial=finished, desc="seeds finished", position=len(seeds),
                                unit="seed", leave=True, dynamic_ncols=True)

    def _line(self, text: str) -> None:
        if self.mode == "lines":
            print(f"{text} | seeds finished {self.finished}/{self.total}", file=self.stream, flush=True)

    def _describe(self, state: _SeedState) -> str:
        return (f"phase {state.phase + 1}/{state.n_phases} (level {state.level}), iteration "
                f"{state.iterations_done}/{state.iterations_total}, {_steps(state.env_steps)} env steps")

    def on_message(self, seed: int, payload: dict[str, Any]) -> None:
        state = self.states[seed]
        event = payload.get("event")
        if event == "start":
            state.status = "running"
            state.phase, state.n_phases = payload["start_phase"], payload["n_phases"]
            state.iterations_done, state.iterations_total = payload["iterations_done"], payload["iterations_total"]
            state.env_steps = payload["env_steps"]
            where = "from scratch" if state.phase == 0 else f"resumed at phase {state.phase + 1}/{state.n_phases}"
            self._line(f"seed {seed}: started {where} (pid {payload['pid']})")
        elif event == "iteration":
            state.phase, state.n_phases, state.level = payload["phase"], payload["n_phases"], payload["level"]
            state.env_steps = payload["env_steps"]
            state.iterations_done, state.iterations_total = payload["iterations_done"], payload["iterations_total"]
            if payload.get("phase_done"):
                self._line(f"seed {seed}: phase {state.phase + 1}/{state.n_phases} (level {state.level}) done, "
                           f"{_steps(state.env_steps)} env steps, success {payload['success_rate']:.0%}")
        bar = self.bars.get(seed)
        if bar is not None and state.iterations_total:
            bar.total = state.iterations_total
            bar.n = state.iterations_done
            bar.set_postfix_str(f"phase {state.phase + 1}/{state.n_phases} L{state.level} "
                                f"{_steps(state.env_steps)} steps", refresh=False)
            bar.refresh()

    def on_result(self, seed: int, result: dict[str, Any]) -> None:
        state = self.states[seed]
        state.status = result["status"]
        if state.status == "done":
            self.finished += 1
        how = "finished" if state.status == "done" else f"{state.status}: {result.get('error')}"
        self._line(f"seed {seed}: {how} ({result.get('wall_seconds', 0.0) / 60:.1f} min)")
        bar = self.bars.get(seed)
        if bar is not None:
            bar.set_postfix_str(how, refresh=True)
        if self.overall is not None:
            self.overall.n = self.finished
            self.overall.refresh()

    def close(self) -> None:
        for bar in [*self.bars.values(), self.overall]:
            if bar is not None:
                bar.close()
