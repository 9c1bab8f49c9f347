"""Multi-seed runs: the leaderboard and its order, best/, TensorBoard runs, dead workers, resume, Ctrl-C, bad input.

Every sweep here trains the quick schedule on a 3 x 3 grid (a few seconds a seed, most of it the
worker's start), with a numbers-only report on a 4 x 4 grid. Every test that runs a sweep is marked
slow (worker processes, Ray, a fresh interpreter): ``pytest -m "not slow"`` keeps only the checks of
input, the score, progress output and the Ctrl-C guard, which take well under a second.
"""

from __future__ import annotations

import importlib.util
import json
import os
import pathlib
import signal
import threading
import time
from typing import Any

import gymnasium as gym
import pytest
import torch
from seed_helpers import WAIT_LIMIT, AfterPhase

from sb3_hlsl import HLSL, train_seeds
from sb3_hlsl.cli import main
from sb3_hlsl.evaluation.score import selection_score
from sb3_hlsl.runs import SweepError

#: the settings of every sweep here
TINY_SWEEP: dict[str, Any] = {"schedule": "quick", "grid_points_per_dim": 3, "report_grid": 4, "images": False,
                              "progress": "lines"}
TINY_CLI = ["--schedule", "quick", "--grid-points", "3", "--report-grid", "4", "--no-report", "--no-progress"]
N_PHASES = 5  # the quick schedule for 3 levels

needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason='needs Ray: pip install "sb3-hlsl[ray]"')


def _result(out: pathlib.Path, seed: int) -> dict[str, Any]:
    return json.loads((out / f"seed_{seed}" / "result.json").read_text())


def _weights(path: pathlib.Path) -> dict[str, torch.Tensor]:
    return HLSL.load(path).policy.state_dict()


def _check_sweep(out: pathlib.Path, seeds: list[int], board: Any, best: HLSL | None) -> None:
    """Sorted by the documented score, best/ is the top row's model, one TensorBoard run per seed."""
    scores = {s: selection_score(json.loads((out / f"seed_{s}" / "metrics.json").read_text())) for s in seeds}
    order = sorted(seeds, key=lambda s: (-scores[s], s))
    assert [r.seed for r in board] == order
    assert [r.score for r in board] == pytest.approx([scores[s] for s in order])
    saved = json.loads((out / "leaderboard.json").read_text())
    assert [row["seed"] for row in saved["seeds"]] == order and saved["best_seed"] == order[0]
    rows = [line for line in (out / "leaderboard.md").read_text().splitlines() if line.startswith("|")]
    assert [cell.strip() for cell in rows[2].split("|")[1:3]] == ["1", str(order[0])]  # rank 1 is the best seed
    top = _weights(out / f"seed_{order[0]}" / "model.zip")
    copied = _weights(out / "best" / "model.zip")
    assert top.keys() == copied.keys() and all(torch.equal(top[k], copied[k]) for k in top)
    if best is not None:
        assert all(torch.equal(top[k], v) for k, v in best.policy.state_dict().items())
    for seed in seeds:
        run = out / "tb" / f"seed_{seed}"
        assert list(run.rglob("events.out.tfevents.*")), f"no TensorBoard events for seed {seed}"
        folder = out / f"seed_{seed}"  # each seed's folder is a complete single-seed run folder
        assert (folder / "run.json").is_file() and (folder / "checkpoints" / "latest.zip").is_file()
        assert len(list((folder / "checkpoints").glob("phase_*_level*.zip"))) == N_PHASES
        assert _result(out, seed)["status"] == "done"


@pytest.mark.slow
def test_process_backend_ranks_seeds_and_copies_the_best(tmp_path: pathlib.Path):
    out = tmp_path / "sweep"
    board, best = train_seeds("CartPole-mod", [3, 0], out, workers=2, **TINY_SWEEP)
    _check_sweep(out, [3, 0], board, best)
    assert {r.status for r in board} == {"done"} and not board.failed


@pytest.mark.slow
def test_select_ranks_by_another_metric(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]):
    out = tmp_path / "sweep"
    assert main(["train", "--seeds", "1", "2", "--out", str(out), "--select", "level_1.travel_range",
                 "--workers", "2", *TINY_CLI]) == 0
    ranges = {s: json.loads((out / f"seed_{s}" / "metrics.json").read_text())["level_1"]["travel_range"]
              for s in (1, 2)}
    saved = json.loads((out / "leaderboard.json").read_text())
    assert saved["select"] == "level_1.travel_range"
    assert [row["seed"] for row in saved["seeds"]] == sorted(ranges, key=lambda s: (-ranges[s], s))
    assert "best: seed" in capsys.readouterr().out


def _run_in_thread(**kwargs: Any) -> tuple[threading.Thread, list[Any]]:
    """train_seeds(**kwargs) in a thread; the list gets its return value, or the exception it raised."""
    results: list[Any] = []

    def sweep() -> None:
        try:
            results.append(train_seeds(**kwargs))
        except BaseException as err:  # handed to the test by _sweep_result
            results.append(err)

    thread = threading.Thread(target=sweep, daemon=True)
    thread.start()
    return thread, results


def _wait_for_flag(path: pathlib.Path, thread: threading.Thread, what: str) -> int:
    """Wait for AfterPhase's flag file (written once the phase's checkpoint is saved); the pid in it."""
    deadline = time.monotonic() + WAIT_LIMIT
    while not path.exists():
        assert thread.is_alive(), f"the sweep ended before {what}"
        assert time.monotonic() < deadline, f"{what} did not happen within {WAIT_LIMIT:.0f} s (no {path.name})"
        thread.join(timeout=0.05)  # returns at once if the sweep ends
    return int(path.read_text())


def _sweep_result(thread: threading.Thread, results: list[Any], what: str) -> Any:
    thread.join(timeout=WAIT_LIMIT)
    assert not thread.is_alive(), f"the sweep did not finish within {WAIT_LIMIT:.0f} s of {what}"
    if isinstance(results[0], BaseException):
        raise results[0]
    return results[0]


@pytest.mark.slow
def test_killed_worker_fails_alone_and_resume_continues_it(tmp_path: pathlib.Path):
    out, flags = tmp_path / "sweep", tmp_path / "flags"
    flags.mkdir()
    pause = AfterPhase(seed=0, phase=1, flag_dir=str(flags))
    thread, results = _run_in_thread(env="CartPole-mod", seeds=[0, 1], out=out, workers=2, callback=pause,
                                     load_best=False, **TINY_SWEEP)
    pid = _wait_for_flag(flags / "seed0.pid", thread, "seed 0's phase 1 ended")  # its checkpoint is saved
    os.kill(pid, signal.SIGKILL)
    board, _ = _sweep_result(thread, results, "the kill")
    by_seed = {r.seed: r for r in board}
    assert by_seed[1].status == "done" and board.best is not None and board.best.seed == 1
    assert by_seed[0].status == "failed" and "SIGKILL" in by_seed[0].error
    assert (out / "seed_0" / "checkpoints" / "phase_01_level2.zip").is_file()
    assert not (out / "seed_0" / "model.zip").exists()

    assert main(["train", "--seeds", "0", "1", "--out", str(out), "--resume", "--no-progress"]) == 0
    resumed = _result(out, 0)
    assert resumed["status"] == "done"
    assert resumed["start_phase"] == 2 and resumed["phases_run"] == N_PHASES - 2  # from its checkpoint, not phase 0
    assert [a["status"] for a in resumed["attempts"]] == ["failed", "done"]
    assert len(_result(out, 1)["attempts"]) == 1  # the finished seed was left alone
    board = json.loads((out / "leaderboard.json").read_text())
    assert {row["seed"]: row["status"] for row in board["seeds"]} == {0: "done", 1: "done"}


@pytest.fixture
def ctrl_c_raises():
    """Python's own SIGINT handler, as in a terminal session.

    A process started in the background by a non-interactive shell (``cmd &``, as CI may run the
    tests) inherits SIGINT as ignored, and Python then leaves it ignored.
    """
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.mark.usefixtures("ctrl_c_raises")
def test_a_ctrl_c_while_a_pipe_message_is_read_waits_for_the_whole_message():
    """The driver's Ctrl-C is held back until the message is read whole (else the pipe is left mid-message)."""
    import multiprocessing

    from sb3_hlsl.runs.local import _interrupt_after

    reader, writer = multiprocessing.Pipe(duplex=False)
    writer.send(("progress", {"phase": 1}))
    got = []
    with pytest.raises(KeyboardInterrupt), _interrupt_after():
        signal.raise_signal(signal.SIGINT)  # its handler has run when this returns: before the read
        got.append(reader.recv())
    assert got == [("progress", {"phase": 1})]  # read whole first, interrupted after
    writer.send("next")
    assert reader.recv() == "next"  # the pipe is still in step
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handler is back


@pytest.mark.usefixtures("ctrl_c_raises")
@pytest.mark.slow
def test_ctrl_c_stops_every_worker_with_resumable_checkpoints(tmp_path: pathlib.Path):
    out, flags = tmp_path / "sweep", tmp_path / "flags"
    flags.mkdir()
    interrupt = AfterPhase(seed=0, phase=1, flag_dir=str(flags), action="interrupt_driver", hold=(1,))
    with pytest.raises(KeyboardInterrupt):
        train_seeds("CartPole-mod", [0, 1], out, workers=2, callback=interrupt, **TINY_SWEEP)
    saved_at = {}
    for seed in (0, 1):
        assert _result(out, seed)["status"] == "interrupted"
        saved = out / f"seed_{seed}" / "checkpoints" / "interrupted.zip"
        saved_at[seed] = HLSL.load(saved).trainer.phase_index
    assert saved_at[0] == 2  # seed 0 was stopped after its phase 1 had ended
    assert main(["train", "--out", str(out), "--resume", "--no-progress"]) == 0  # the sweep's own seeds
    for seed in (0, 1):
        result = _result(out, seed)
        assert result["status"] == "done" and result["start_phase"] == saved_at[seed], result
        assert [a["status"] for a in result["attempts"]] == ["interrupted", "done"]


def test_progress_bars_show_every_seed(capsys: pytest.CaptureFixture[str]):
    pytest.importorskip("tqdm")
    from sb3_hlsl.runs.progress import SweepProgress

    shown = SweepProgress([4, 7], "bars")
    shown.on_message(4, {"event": "start", "pid": 1, "start_phase": 0, "n_phases": 19, "iterations_done": 0,
                         "iterations_total": 80, "env_steps": 0})
    shown.on_message(4, {"event": "iteration", "phase": 2, "n_phases": 19, "level": 1, "iteration": 1,
                         "env_steps": 2_500_000, "iterations_done": 12, "iterations_total": 80,
                         "success_rate": 1.0, "phase_done": True})
    shown.on_result(7, {"status": "failed", "error": "worker killed by SIGKILL", "wall_seconds": 3.0})
    shown.close()
    err = capsys.readouterr().err
    assert "seed 4" in err and "12/80" in err and "phase 3/19 L1 2.5M steps" in err
    assert "seed 7" in err and "failed: worker killed by SIGKILL" in err
    assert "seeds finished" in err


# ---------------------------------------------------------------------------------------------- Ray
@needs_ray
@pytest.mark.slow
def test_ray_backend_starts_and_stops_ray_itself(tmp_path: pathlib.Path):
    import ray

    if ray.is_initialized():
        pytest.skip("Ray is already running in this process")
    board, _ = train_seeds("CartPole-mod", [5], tmp_path / "sweep", backend="ray", workers=1, load_best=False,
                           **TINY_SWEEP)
    assert board.best is not None and board.best.seed == 5
    assert not ray.is_initialized()  # the Ray it started is shut down again


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    # Ray's workers do not inherit the driver's sys.path: they need it to unpickle seed_helpers' callbacks.
    here = str(pathlib.Path(__file__).parent)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join([here, os.environ.get("PYTHONPATH", "")])}})
    yield ray
    ray.shutdown()


@needs_ray
@pytest.mark.slow
def test_ray_backend_ranks_seeds_and_copies_the_best(tmp_path: pathlib.Path, local_ray: Any):
    out = tmp_path / "sweep"
    board, best = train_seeds("CartPole-mod", [0, 1], out, backend="ray", **TINY_SWEEP)
    _check_sweep(out, [0, 1], board, best)


@needs_ray
@pytest.mark.slow
def test_ray_retry_resumes_a_killed_seed_from_its_checkpoint(tmp_path: pathlib.Path, local_ray: Any):
    out, flags = tmp_path / "sweep", tmp_path / "flags"
    flags.mkdir()
    pause = AfterPhase(seed=0, phase=1, flag_dir=str(flags))
    thread, results = _run_in_thread(env="CartPole-mod", seeds=[0, 1], out=out, backend="ray", callback=pause,
                                     max_retries=1, **TINY_SWEEP)
    pid = _wait_for_flag(flags / "seed0.pid", thread, "seed 0's phase 1 ended")  # its checkpoint is in the store
    os.kill(pid, signal.SIGKILL)
    board, best = _sweep_result(thread, results, "the kill")
    result = _result(out, 0)
    assert result["status"] == "done" and result["start_phase"] == 2 and result["phases_run"] == N_PHASES - 2
    _check_sweep(out, [0, 1], board, best)


# ---------------------------------------------------------------------------------------------- bad input
def _one_line_error(capsys: pytest.CaptureFixture[str], code: int, *needles: str) -> None:
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sb3-hlsl: error: "), err
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--seeds", "0", "1", "0"], ("seed 0", "more than once")),
        (["--seeds"], ("--seeds", "expected at least one argument")),
        (["--seeds", "0", "--workers", "0"], ("--workers", "positive integer")),
        (["--seeds", "0", "--backend", "ray", "--ray-address", "127.0.0.1:1"], ("cannot reach the Ray cluster",)),
        (["--seeds", "0", "--ray-address", "127.0.0.1:1"], ("--backend ray",)),
        (["--seeds", "0", "--select", "level_3.sucess_rate"], ("did you mean 'level_3.success_rate'",)),
        (["--seeds", "0", "--select", "level_4.success_rate"], ("levels 1 to 3",)),
        (["--seeds", "0", "--seed", "1"], ("--seed", "--seeds")),
    ],
)
def test_bad_sweep_input_is_one_line(args: list[str], needles: tuple[str, ...], tmp_path: pathlib.Path,
                                     capsys: pytest.CaptureFixture[str]):
    if "ray" in args and importlib.util.find_spec("ray") is None:
        pytest.skip("needs Ray")
    _one_line_error(capsys, main(["train", *args, "--out", str(tmp_path / "o"), *TINY_CLI]), *needles)
    assert not (tmp_path / "o" / "seed_0").exists()


def test_ray_backend_without_ray_names_the_extra(tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]):
    import sb3_hlsl.runs.ray_backend as ray_backend

    monkeypatch.setattr(ray_backend, "ray_available", lambda: False)
    code = main(["train", "--seeds", "0", "--backend", "ray", "--out", str(tmp_path / "o"), *TINY_CLI])
    _one_line_error(capsys, code, 'pip install "sb3-hlsl[ray]"')


def test_out_holding_a_single_seed_run_is_refused(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]):
    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "latest.zip").write_bytes(b"a model")
    code = main(["train", "--seeds", "0", "1", "--out", str(out), *TINY_CLI])
    _one_line_error(capsys, code, "single-seed run", "--force", "another --out")
    assert (out / "checkpoints" / "latest.zip").read_bytes() == b"a model"
    (out / "sweep.json").write_text("{}")  # and the other way round
    code = main(["train", "--out", str(out), "--force", *TINY_CLI])
    _one_line_error(capsys, code, "multi-seed run")


def test_train_seeds_refuses_an_env_object(tmp_path: pathlib.Path):
    with pytest.raises(SweepError, match="registered env id"):
        train_seeds(gym.make("CartPole-mod"), [0], tmp_path / "o")
    with pytest.raises(SweepError, match="more than once"):
        train_seeds("CartPole-mod", [1, 1], tmp_path / "o")
    with pytest.raises(SweepError, match="no seeds"):
        train_seeds("CartPole-mod", [], tmp_path / "o")


@needs_ray
@pytest.mark.usefixtures("ctrl_c_raises")
@pytest.mark.slow
def test_ray_ctrl_c_cancels_the_seeds_with_resumable_checkpoints(tmp_path: pathlib.Path, local_ray: Any):
    out, flags = tmp_path / "sweep", tmp_path / "flags"
    flags.mkdir()
    interrupt = AfterPhase(seed=0, phase=1, flag_dir=str(flags), action="interrupt_driver", hold=(1,),
                           driver_pid=os.getpid())
    with pytest.raises(KeyboardInterrupt):
        train_seeds("CartPole-mod", [0, 1], out, backend="ray", callback=interrupt, **TINY_SWEEP)
    saved = out / "seed_0" / "checkpoints" / "interrupted.zip"
    assert _result(out, 0)["status"] == "interrupted" and saved.is_file()
    assert HLSL.load(saved).trainer.phase_index == 2
    assert main(["train", "--seeds", "0", "1", "--out", str(out), "--resume", "--no-progress", "--backend", "ray"]) == 0
    assert _result(out, 0)["start_phase"] == 2 and _result(out, 0)["status"] == "done"


def test_selection_score_has_the_documented_terms():
    import math

    def level(rate: float, std: float | None, n_eff: float | None = None) -> dict[str, Any]:
        entry: dict[str, Any] = {"success_rate": rate, "travel_std": std}
        if n_eff is not None:
            entry["repertoire"] = {"n_eff": n_eff, "n_skills_probed": 16}
        return entry

    plain = {"n_levels": 3, "level_1": level(1.0, 0.1), "level_2": level(0.9, 1.0), "level_3": level(0.95, 9.0)}
    assert selection_score(plain) == pytest.approx(0.9 * math.log(10.0))  # weakest level x ln(1 + top spread)
    rich = {"n_levels": 3, "level_1": level(1.0, 0.1, 4.0), "level_2": level(0.9, 1.0, 8.0),
            "level_3": level(0.95, 9.0, 4.0)}
    assert selection_score(rich) == pytest.approx(0.9 * math.log(10.0) * (8 / 16 + 4 / 16) / 2)  # levels >= 2
    no_position = {"n_levels": 1, "level_1": level(0.8, None, 16.0)}
    assert selection_score(no_position) == pytest.approx(0.8)


@pytest.mark.slow
def test_unguarded_script_fails_its_seeds_and_keeps_the_folder(tmp_path: pathlib.Path):
    """A script that calls train_seeds without ``if __name__ == "__main__"``: spawned workers re-import it.

    Their own train_seeds call must stop with the fix named, before it wipes OUT (force=True here), so
    each seed still ends with a recorded failure.
    """
    import subprocess
    import sys

    out = tmp_path / "sweep"
    script = tmp_path / "unguarded.py"
    script.write_text(
        "from sb3_hlsl import train_seeds\n"
        f"board, _ = train_seeds('CartPole-mod', [0, 1], {str(out)!r}, workers=2, force=True, progress='none',\n"
        "                       load_best=False, images=False, schedule='quick')\n"
        "print('STATUSES', [r.status for r in board])\n"
    )
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=WAIT_LIMIT)
    assert 'put the call under `if __name__ == "__main__":`' in done.stderr
    assert "STATUSES ['failed', 'failed']" in done.stdout
    for seed in (0, 1):
        assert json.loads((out / f"seed_{seed}" / "result.json").read_text())["status"] == "failed"
