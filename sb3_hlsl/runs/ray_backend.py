"""The ``ray`` backend: each seed a Ray task with ``num_cpus=1``, on this machine or on a Ray cluster.

No shared filesystem is assumed: a task trains in a temporary folder on whichever node runs it,
and everything it writes travels to the driver as bytes, through a small actor (the *seed store*)
that the driver drains every half second and writes into the sweep's folder:

- each phase's checkpoint files, as soon as the phase ends (so ``OUT/seed_<k>/checkpoints/`` is
  current, and ``--resume`` works even after the driver itself died);
- the new bytes of the TensorBoard event files at every phase end (``OUT/tb/`` is live, a phase
  behind);
- at the end, ``model.zip``, the report and anything else in the folder.

The store also keeps each seed's newest checkpoint in memory. A task that starts asks it for one,
so a Ray retry after a dead worker or a lost node (``max_retries``) resumes from the seed's last
finished phase, not from scratch; a ``--resume`` seeds the store from the folders on disk.

Ctrl-C: the driver cancels the running tasks (Ray raises KeyboardInterrupt in them), each saves
``interrupted.zip`` and sends it before ending.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import re
import shutil
import signal
import socket
import tempfile
import time
from collections.abc import Callable
from typing import Any

from sb3_hlsl.runs.folder import CHECKPOINTS, RUN_FILE, TENSORBOARD, atomic_write, newest_checkpoint
from sb3_hlsl.runs.worker import SeedTask, run_seed

__all__ = ["check_ray_address", "ray_available", "run_ray"]

OnMessage = Callable[[int, dict[str, Any]], None]
#: seconds the driver waits for cancelled tasks to save their interrupted.zip
INTERRUPT_GRACE_SECONDS = 120.0


def ray_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def check_ray_address(address: str, timeout: float = 5.0) -> None:
    """Raise ConnectionError unless something answers at ``address`` (``host:port`` or ``ray://host:port``).

    Ray's own ``ray.init(address=...)`` retries an unreachable address for minutes; this fails in seconds.
    ``auto`` (the cluster this machine belongs to) is left to Ray.
    """
    if address == "auto":
        return
    target = address.split("://", 1)[-1]
    host, _, port_text = target.rpartition(":")
    if not host or not port_text.isdigit():
        raise ConnectionError(f"cannot read Ray address {address!r}: expected host:port (e.g. 10.0.0.5:6379) or 'auto'")
    try:
        with socket.create_connection((host, int(port_text)), timeout=timeout):
            pass
    except OSError as err:
        raise ConnectionError(
            f"cannot reach the Ray cluster at {address!r} ({err.strerror or err}); start one with 'ray start --head' "
            "on the head node, or check the address and port"
        ) from None


class _SeedStore:
    """Ray actor: the seeds' newest checkpoints (for retries) and an outbox of messages and files for the driver."""

    def __init__(self, checkpoints: dict[int, tuple[bytes, bytes]]) -> None:
        self.checkpoints = dict(checkpoints)  # seed -> (run.json bytes, newest checkpoint bytes)
        self.outbox: list[tuple[int, str, Any]] = []

    def resume_point(self, seed: int) -> tuple[bytes, bytes] | None:
        return self.checkpoints.get(seed)

    def message(self, seed: int, payload: dict[str, Any]) -> None:
        self.outbox.append((seed, "message", payload))

    def files(
        self, seed: int, chunks: list[tuple[str, int, bytes]], run_json: bytes | None, newest: bytes | None
    ) -> None:
        """File chunks (path, offset, bytes; offset -1 = the whole file); ``newest``: the checkpoint to resume from."""
        if newest is not None and run_json is not None:
            self.checkpoints[seed] = (run_json, newest)
        self.outbox.append((seed, "files", chunks))

    def drain(self) -> list[tuple[int, str, Any]]:
        out, self.outbox = self.outbox, []
        return out


class _FileSender:
    """Sends a run folder's files to the store: checkpoints whole, other files as their new bytes."""

    def __init__(self, store: Any, seed: int, folder: pathlib.Path) -> None:
        self.store, self.seed, self.folder = store, seed, folder
        self.sent: dict[str, int] = {}

    def _tails(self, under: pathlib.Path) -> list[tuple[str, int, bytes]]:
        chunks = []
        for path in sorted(p for p in under.rglob("*") if p.is_file()):
            rel = path.relative_to(self.folder).as_posix()
            if rel.startswith(f"{CHECKPOINTS}/"):
                continue
            offset = self.sent.get(rel, 0)
            data = path.read_bytes()[offset:]
            if data or rel not in self.sent:
                chunks.append((rel, offset, data))
                self.sent[rel] = offset + len(data)
        return chunks

    def checkpoints(self, paths: list[pathlib.Path]) -> None:
        import ray

        chunks = [(p.relative_to(self.folder).as_posix(), -1, p.read_bytes()) for p in paths if p.is_file()]
        newest = chunks[-1][2] if chunks else None  # latest.zip (a phase end) or interrupted.zip
        chunks += self._tails(self.folder / TENSORBOARD) if (self.folder / TENSORBOARD).is_dir() else []
        run_json = self.folder / RUN_FILE
        ray.get(self.store.files.remote(self.seed, chunks, run_json.read_bytes() if run_json.is_file() else None,
                                        newest))

    def everything(self) -> None:
        import ray

        ray.get(self.store.files.remote(self.seed, self._tails(self.folder), None, None))


def _seed_task(task: SeedTask, store: Any) -> dict[str, Any]:
    """The Ray task: train one seed in a temporary folder on this node, sending its files to the store."""
    import ray  # noqa: F401  (imported in the worker)

    # Ray's cancel (Ctrl-C on the driver) interrupts a running task through SIGINT. Workers of a Ray
    # started from a background process (`cmd &`, nohup, CI) inherit SIGINT as ignored, so a task
    # would never see it: take Python's own handler back (possible only on the main thread).
    with contextlib.suppress(ValueError):
        signal.signal(signal.SIGINT, signal.default_int_handler)
    scratch = pathlib.Path(tempfile.mkdtemp(prefix=f"sb3-hlsl-seed{task.seed}-"))
    try:
        folder = scratch / task.folder.name
        (folder / CHECKPOINTS).mkdir(parents=True)
        start = ray_get(store.resume_point.remote(task.seed))
        if start is not None:
            run_json, checkpoint = start
            (folder / RUN_FILE).write_bytes(run_json)
            (folder / CHECKPOINTS / "latest.zip").write_bytes(checkpoint)
        sender = _FileSender(store, task.seed, folder)
        local = SeedTask(task.spec, folder, resume=start is not None, callback=task.callback)
        result = run_seed(local, lambda payload: store.message.remote(task.seed, payload), sender.checkpoints)
        sender.everything()
        return result
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def ray_get(ref: Any) -> Any:
    import ray

    return ray.get(ref)


def _last_line(err: BaseException) -> str:
    """The informative line of a Ray error: the last of its text (a traceback's exception line), without colours."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(err)).strip()
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else type(err).__name__


def _write_chunks(folder: pathlib.Path, chunks: list[tuple[str, int, bytes]]) -> None:
    for rel, offset, data in chunks:
        path = folder / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        if offset < 0:  # a whole file: atomically, as HLSL saves its own
            atomic_write(path, data)
            continue
        mode = "r+b" if path.exists() and offset > 0 else "wb"
        with open(path, mode) as handle:
            handle.seek(offset)
            handle.write(data)
            handle.truncate()


def run_ray(
    tasks: list[SeedTask],
    workers: int | None,
    on_message: OnMessage,
    on_result: OnMessage,
    address: str | None = None,
    max_retries: int = 2,
) -> None:
    """Run every task as a Ray task (at most ``workers`` in flight; None: as many as Ray schedules).

    Joins the cluster at ``address`` (or starts Ray here with ``workers`` CPUs) unless Ray is
    already initialised in this process; a Ray it started is shut down at the end.
    """
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address is not None:
            ray.init(address=address, **kwargs)
        else:
            ray.init(num_cpus=workers or os.cpu_count() or 1, **kwargs)
    try:
        initial: dict[int, tuple[bytes, bytes]] = {}
        for task in tasks:
            newest = newest_checkpoint(task.folder) if task.resume else None
            if newest is not None and (task.folder / RUN_FILE).is_file():
                initial[task.seed] = ((task.folder / RUN_FILE).read_bytes(), newest.read_bytes())
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=True)
        store = ray.remote(num_cpus=0)(_SeedStore).options(scheduling_strategy=here).remote(initial)
        remote = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(_seed_task)
        folders = {task.seed: task.folder for task in tasks}

        def drain() -> None:
            for seed, kind, payload in ray.get(store.drain.remote()):  # type: ignore[attr-defined]
                if kind == "files":
                    _write_chunks(folders[seed], payload)
                else:
                    on_message(seed, payload)

        pending = list(tasks)
        running: dict[Any, SeedTask] = {}
        limit = workers or len(tasks)
        try:
            while pending or running:
                while pending and len(running) < limit:
                    task = pending.pop(0)
                    running[remote.remote(task, store)] = task
                ready, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
                drain()
                for ref in ready:
                    task = running.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayError as err:
                        result = {"seed": task.seed, "status": "failed",
                                  "error": f"{type(err).__name__} after {max_retries} retries: {_last_line(err)}"}
                    drain()
                    on_result(task.seed, result)
        except KeyboardInterrupt:
            for ref in running:
                ray.cancel(ref)
            deadline = time.monotonic() + INTERRUPT_GRACE_SECONDS
            while running and time.monotonic() < deadline:
                ready, _ = ray.wait(list(running), num_returns=len(running), timeout=0.5)
                drain()
                for ref in ready:
                    task = running.pop(ref)
                    on_result(task.seed, {"seed": task.seed, "status": "interrupted",
                                          "error": "interrupted; resumable from checkpoints/interrupted.zip"})
            for ref, task in running.items():  # did not stop in time: end it, its phase checkpoints remain
                ray.cancel(ref, force=True)
                on_result(task.seed, {"seed": task.seed, "status": "interrupted",
                                      "error": "stopped by force after Ctrl-C; resumable from its latest checkpoint"})
            drain()
            raise
    finally:
        if started_here:
            ray.shutdown()
