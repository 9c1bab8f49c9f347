"""Callbacks the multi-seed tests hand to train_seeds; in their own module so spawned workers can import them."""

from __future__ import annotations

import os
import pathlib
import signal
import time
from collections.abc import Callable

from stable_baselines3.common.callbacks import BaseCallback

#: seconds a worker waits for the test's next move (each normally comes within seconds)
WAIT_LIMIT = 120.0


def write_flag(path: pathlib.Path, text: str) -> None:
    """Write ``path`` atomically: a test polling for it never reads it half written."""
    partial = path.with_name(path.name + ".partial")
    partial.write_text(text)
    os.replace(partial, path)


def _wait_until(done: Callable[[], bool]) -> bool:
    """Wait (short sleeps) until ``done()`` or WAIT_LIMIT; whether it came true.

    Short sleeps, not one long wait: Ray delivers its cancel as an asynchronous exception, which is
    seen only between Python steps, and the local backend's SIGTERM interrupts a sleep at once.
    """
    deadline = time.monotonic() + WAIT_LIMIT
    while not done():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


class AfterPhase(BaseCallback):
    """In seed ``seed``'s first attempt, once phase ``phase`` has ended: act.

    HLSL writes the phase's checkpoint before any callback sees the iteration (and the Ray backend's
    own callback, which runs first, has handed it to the seed store), so when this callback writes
    its pid file the checkpoint is already saved: a test that waits for the file needs no sleep.

    ``action``: ``"pause"`` writes the worker's pid to ``flag_dir/seed<k>.pid`` and waits to be
    killed; ``"interrupt_driver"`` waits until every seed of ``hold`` is held (below), writes the
    pid file, sends SIGINT to the driver (a Ctrl-C that reaches only it: ``driver_pid``, or the
    worker's parent, the local backend's driver) and waits to be stopped.
    Each seed of ``hold`` stops at the end of its first iteration, writes ``flag_dir/seed<k>.held``
    and waits to be stopped, so it is still running when the interrupt comes.
    A later attempt of a seed (its pid or held file exists) goes on untouched.
    """

    def __init__(self, seed: int, phase: int, flag_dir: str, action: str = "pause", hold: tuple[int, ...] = (),
                 driver_pid: int | None = None):
        super().__init__()
        self.driver_pid = driver_pid
        self.seed, self.phase, self.flag_dir, self.action = seed, phase, pathlib.Path(flag_dir), action
        self.hold = tuple(hold)

    def _on_step(self) -> bool:
        record = self.locals.get("record")
        if record is None:
            return True
        if self.model.seed in self.hold:
            held = self.flag_dir / f"seed{self.model.seed}.held"
            if not held.exists():
                write_flag(held, str(os.getpid()))
                _wait_until(lambda: False)  # until stopped
            return True
        if self.model.seed != self.seed:
            return True
        flag = self.flag_dir / f"seed{self.seed}.pid"
        if not record.phase_done or record.phase_index != self.phase or flag.exists():
            return True
        if self.action == "interrupt_driver":
            _wait_until(lambda: all((self.flag_dir / f"seed{k}.held").exists() for k in self.hold))
        write_flag(flag, str(os.getpid()))
        if self.action == "interrupt_driver":
            os.kill(self.driver_pid or os.getppid(), signal.SIGINT)
        _wait_until(lambda: False)  # until killed or stopped
        return True
