"""Callbacks the multi-seed tests hand to train_seeds; in their own module so spawned workers can import them."""

from __future__ import annotations

import os
import pathlib
import signal
import time

from stable_baselines3.common.callbacks import BaseCallback


class AfterPhase(BaseCallback):
    """In seed ``seed``'s first attempt, once phase ``phase`` has ended (its checkpoint written): act.

    ``action``: ``"pause"`` writes the worker's pid to ``flag_dir/seed<k>.pid`` and waits to be
    killed; ``"interrupt_driver"`` sends SIGINT to the driver (a Ctrl-C that reaches only it:
    ``driver_pid``, or the worker's parent, the local backend's driver) and waits to be stopped.
    Other seeds sleep ``others_sleep`` seconds after each iteration, so they are still running then.
    A later attempt of the seed (the pid file exists) goes on untouched.
    """

    def __init__(self, seed: int, phase: int, flag_dir: str, action: str = "pause", others_sleep: float = 0.0,
                 driver_pid: int | None = None):
        super().__init__()
        self.driver_pid = driver_pid
        self.seed, self.phase, self.flag_dir, self.action = seed, phase, pathlib.Path(flag_dir), action
        self.others_sleep = others_sleep

    def _on_step(self) -> bool:
        record = self.locals.get("record")
        if record is None:
            return True
        if self.model.seed != self.seed:
            time.sleep(self.others_sleep)
            return True
        flag = self.flag_dir / f"seed{self.seed}.pid"
        if not record.phase_done or record.phase_index != self.phase or flag.exists():
            return True
        flag.write_text(str(os.getpid()))
        if self.action == "interrupt_driver":
            os.kill(self.driver_pid or os.getppid(), signal.SIGINT)
        # Wait to be killed or stopped (however long a loaded machine takes), in short sleeps: Ray
        # delivers its cancel as an asynchronous exception, which is seen only between Python steps.
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            time.sleep(0.05)
        return True
