"""The ``process`` backend: each seed in its own local worker process, at most ``workers`` at once.

Why not ``concurrent.futures.ProcessPoolExecutor``: when one of its workers dies (killed by the
OOM killer, a ``kill -9``), the whole pool is marked broken and every other running and pending
seed fails with it. Here each seed gets a fresh ``spawn`` process and its own pipe, so a dead
worker costs only its own seed (the leaderboard names the signal), and the seed's checkpoints stay
in its folder for ``--resume``. A fresh process per seed also means nothing (torch threads, RNG
state, the C++ kernel's thread pool) leaks from one seed into the next.

Each worker trains with one torch thread (HLSL's default ``n_threads=1``): the steps are small
and latency-bound, so one seed per core is the fastest way to use a machine (docs/benchmarks.md).

Interrupts: workers ignore SIGINT (a terminal's Ctrl-C reaches the whole process group, and a
second interrupt during the first one's save would lose it). The driver catches the Ctrl-C and
sends each worker one SIGTERM, which the worker turns into a single KeyboardInterrupt: HLSL rolls
back to the last finished iteration and saves ``checkpoints/interrupted.zip``. A worker whose
driver has died stops the same way at its next iteration. The driver reads each pipe message whole
before it lets a Ctrl-C through (:func:`_interrupt_after`): a KeyboardInterrupt between a message's
length header and its body would leave the pipe mid-message, and the cleanup's next read would
unpickle garbage.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from sb3_hlsl.runs.worker import SeedTask, run_seed

__all__ = ["run_local"]

OnMessage = Callable[[int, dict[str, Any]], None]
#: seconds a worker gets to save interrupted.zip after the driver's SIGTERM before it is killed
INTERRUPT_GRACE_SECONDS = 120.0


def _interrupt_once(signum: int, frame: Any) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def _worker_main(task: SeedTask, conn: multiprocessing.connection.Connection) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _interrupt_once)
    parent = os.getppid()

    def report(payload: dict[str, Any]) -> None:
        if os.getppid() != parent:  # the driver is gone: stop at this safe point, checkpoints saved
            raise KeyboardInterrupt
        try:
            conn.send(("message", payload))
        except (BrokenPipeError, OSError):
            raise KeyboardInterrupt from None

    result = run_seed(task, report)
    with contextlib.suppress(BrokenPipeError, OSError):
        conn.send(("result", result))
    conn.close()
    sys.exit(0 if result["status"] == "done" else 1)


@contextlib.contextmanager
def _interrupt_after() -> Any:
    """Hold a Ctrl-C (SIGINT) back until the block is done, then deliver it as the old handler would.

    Only the main thread can set signal handlers; elsewhere the block runs unprotected.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught:
            if callable(previous):
                previous(signal.SIGINT, None)
            elif previous == signal.SIG_DFL:
                raise KeyboardInterrupt


def _death(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"worker killed by {name}; resumable from its latest checkpoint"
    return f"worker exited with code {exitcode} before reporting a result"


def run_local(
    tasks: list[SeedTask],
    workers: int,
    on_message: OnMessage,
    on_result: OnMessage,
) -> None:
    """Run every task, ``workers`` at a time; each worker's messages and final result go to the callbacks.

    A worker that dies without a result gets a ``failed`` result that names how it died.
    On KeyboardInterrupt every running worker is stopped (checkpoints saved) before it propagates.
    """
    context = multiprocessing.get_context("spawn")
    pending = list(tasks)
    running: dict[int, tuple[Any, multiprocessing.connection.Connection, SeedTask]] = {}
    results: dict[int, dict[str, Any]] = {}

    def receive(seed: int, conn: multiprocessing.connection.Connection) -> bool:
        """Handle what ``conn`` holds; False once the pipe is closed."""
        try:
            while conn.poll():
                with _interrupt_after():  # a message is read and stored whole, or not at all
                    kind, payload = conn.recv()
                    if kind == "result":
                        results[seed] = payload
                    else:
                        on_message(seed, payload)
        except (EOFError, OSError):
            return False
        return True

    def reap(seed: int) -> None:
        process, conn, _ = running.pop(seed)
        receive(seed, conn)
        process.join()
        conn.close()
        result = results.pop(seed, None)
        on_result(seed, result or {"seed": seed, "status": "failed", "error": _death(process.exitcode)})

    try:
        while pending or running:
            while pending and len(running) < workers:
                task = pending.pop(0)
                reader, writer = context.Pipe(duplex=False)
                process = context.Process(target=_worker_main, args=(task, writer), name=f"hlsl-seed-{task.seed}")
                process.start()
                writer.close()
                running[task.seed] = (process, reader, task)
            handles: list[Any] = [h for p, c, _ in running.values() for h in (c, p.sentinel)]
            multiprocessing.connection.wait(handles, timeout=1.0)
            for seed, (process, conn, _) in list(running.items()):
                open_pipe = receive(seed, conn)
                if not process.is_alive() or not open_pipe:
                    reap(seed)
    except KeyboardInterrupt:
        for process, _, _ in running.values():
            if process.is_alive() and process.pid is not None:
                os.kill(process.pid, signal.SIGTERM)
        deadline = time.monotonic() + INTERRUPT_GRACE_SECONDS
        for seed, (process, conn, _) in list(running.items()):
            while process.is_alive() and time.monotonic() < deadline:
                receive(seed, conn)
                process.join(timeout=0.2)
            if process.is_alive():
                process.kill()
            reap(seed)
        raise
