"""The ``sb3-hlsl`` command line: train / report / render, resuming, and one-line errors for bad input."""

from __future__ import annotations

import importlib.util
import json
import os
import pathlib
import subprocess
import sys
import zipfile

import pytest

from sb3_hlsl.cli import main
from sb3_hlsl.evaluation.report import LEVEL_KEYS

#: a tiny run: the quick schedule on a 3 x 3 training grid, a 4 x 4 report grid and a 3 x 3 atlas
TINY_TRAIN = ["--schedule", "quick", "--grid-points", "3", "--report-grid", "4", "--atlas-grid", "3", "--no-progress"]
LEVELS = (1, 2, 3)

needs_pictures = pytest.mark.skipif(importlib.util.find_spec("matplotlib") is None, reason="needs matplotlib")
needs_video = pytest.mark.skipif(
    importlib.util.find_spec("imageio_ffmpeg") is None or importlib.util.find_spec("pygame") is None,
    reason="needs imageio-ffmpeg and pygame",
)


def _non_empty(path: pathlib.Path) -> bool:
    return path.is_file() and path.stat().st_size > 0


def _check_report(folder: pathlib.Path, env: str = "CartPole-mod") -> dict:
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["env"] == env and metrics["n_levels"] == 3 and metrics["model"]
    for level in LEVELS:
        entry = metrics[f"level_{level}"]
        assert set(LEVEL_KEYS) <= set(entry), entry
        assert 0.0 <= entry["success_rate"] <= 1.0
        assert entry["n_skills"] == 16 and entry["horizon"] == (7, 70, 490)[level - 1]
        assert entry["travel_range"] is not None
        repertoire = entry["repertoire"]  # issue 12's measures, by the same code as the benchmarks
        assert 1.0 <= repertoire["n_eff"] <= 16.0 + 1e-6 and repertoire["n_skills_probed"] == 16
        assert 0.0 <= repertoire["survival_reset"] <= 1.0 and repertoire["mu_var_0"] >= 0.0
    report = (folder / "report.md").read_text()
    assert "| level |" in report and "## Skill repertoire per level" in report and "N_eff" in report
    for level in LEVELS:
        for name in (f"atlas_level{level}.png", f"latent_map_level{level}.png"):
            assert _non_empty(folder / name), name
            assert f"]({name})" in report  # embedded with a relative link
    return metrics


def _assert_one_line_error(capsys: pytest.CaptureFixture[str], code: int, *needles: str) -> str:
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("sb3-hlsl: error: ")
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    """One finished tiny run, shared by the tests that only read it."""
    out = tmp_path_factory.mktemp("cli") / "run"
    assert main(["train", "--out", str(out), *TINY_TRAIN]) == 0
    return out


@pytest.fixture(scope="module")
def untrained_run(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    """A run folder with an untrained 3-level model.zip and a run.json: enough for refusals, bad input and render.

    Made in a fraction of a second, so those tests need not wait for ``run_dir``'s training and report.
    """
    from sb3_hlsl import HLSL

    out = tmp_path_factory.mktemp("cli") / "untrained"
    out.mkdir()
    HLSL("CartPole-mod", schedule="quick", grid_points_per_dim=3).save(out / "model.zip")
    (out / "run.json").write_text(json.dumps({"env": "CartPole-mod"}) + "\n")
    return out


# ---------------------------------------------------------------------------------------------- train
@needs_pictures
@pytest.mark.slow  # trains and reports a run (the run_dir fixture)
def test_train_writes_a_complete_run_folder(run_dir: pathlib.Path):
    assert _non_empty(run_dir / "model.zip")
    assert json.loads((run_dir / "run.json").read_text())["env"] == "CartPole-mod"
    checkpoints = run_dir / "checkpoints"
    assert _non_empty(checkpoints / "latest.zip")
    assert len(list(checkpoints.glob("phase_*_level*.zip"))) == 5  # one per phase of the quick schedule
    assert list((run_dir / "tb").rglob("events.out.tfevents.*"))
    _check_report(run_dir)


def test_train_refuses_a_folder_that_holds_a_run(untrained_run: pathlib.Path, capsys: pytest.CaptureFixture[str]):
    before = (untrained_run / "model.zip").stat().st_mtime_ns
    code = main(["train", "--out", str(untrained_run), *TINY_TRAIN])
    _assert_one_line_error(capsys, code, "already holds a run", "--resume", "--force")
    assert (untrained_run / "model.zip").stat().st_mtime_ns == before


@pytest.mark.slow  # trains a run
def test_train_force_starts_over(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]):
    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "interrupted.zip").write_bytes(b"stale")
    assert main(["train", "--out", str(out), *TINY_TRAIN, "--no-report", "--force"]) == 0
    assert not (out / "checkpoints" / "interrupted.zip").exists()  # a stale checkpoint cannot be resumed later
    assert _non_empty(out / "model.zip") and _non_empty(out / "checkpoints" / "latest.zip")
    assert "model:" in capsys.readouterr().out


@pytest.mark.slow  # trains a run
def test_interrupt_then_resume(tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch,
                               capsys: pytest.CaptureFixture[str]):
    """Ctrl-C in the 3rd iteration: exit 130 with a resume hint; --resume finishes the run from interrupted.zip."""
    from sb3_hlsl.hlsl.hlsl import HLSL
    from sb3_hlsl.training.trainer import HLSLTrainer

    monkeypatch.chdir(tmp_path)  # also checks the default run folder
    original = HLSLTrainer.run_iteration
    calls = {"n": 0}

    def interrupted(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(HLSLTrainer, "run_iteration", interrupted)
    tiny = [a for a in TINY_TRAIN if a != "--no-progress"]  # with the progress bar, this once
    assert main(["train", *tiny, "--no-report"]) == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err
    hint = [line for line in err.splitlines() if line.startswith("sb3-hlsl: interrupted")]
    assert len(hint) == 1 and "--resume" in hint[0], err
    out = tmp_path / "runs" / "hlsl-CartPole-mod-seed0"
    saved = out / "checkpoints" / "interrupted.zip"
    assert _non_empty(saved) and not (out / "model.zip").exists()
    steps_at_interrupt = HLSL.load(saved).num_timesteps

    monkeypatch.setattr(HLSLTrainer, "run_iteration", original)
    assert main(["train", "--resume", "--no-progress", "--no-report"]) == 0
    printed = capsys.readouterr().out
    assert "resuming" in printed and "interrupted.zip" in printed
    model = HLSL.load(out / "model.zip")
    assert model.trainer.done
    assert model.num_timesteps > steps_at_interrupt
    # Resuming a finished run just rewrites the model.
    assert main(["train", "--resume", "--no-progress", "--no-report"]) == 0
    assert "already finished" in capsys.readouterr().out


def test_resume_needs_a_checkpoint(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]):
    code = main(["train", "--out", str(tmp_path / "nothing"), "--resume"])
    _assert_one_line_error(capsys, code, "nothing to resume")


# ---------------------------------------------------------------------------------------------- report / render
@needs_pictures
@pytest.mark.slow
def test_report_command(run_dir: pathlib.Path, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]):
    out = tmp_path / "report"
    assert main(["report", str(run_dir / "model.zip"), "--out", str(out), "--grid", "4", "--atlas-grid", "3"]) == 0
    printed = capsys.readouterr().out
    assert "| level |" in printed and "success" in printed  # the table on the terminal
    metrics = _check_report(out)
    assert metrics["model"] == str(run_dir / "model.zip")


@pytest.mark.slow
def test_report_numbers_only(run_dir: pathlib.Path, tmp_path: pathlib.Path):
    out = tmp_path / "numbers"
    assert main(["report", str(run_dir), "--out", str(out), "--grid", "2", "--no-images"]) == 0  # a run folder works
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["level_3"]["n_skills"] == 4 and metrics["env"] == "CartPole-mod"
    assert _non_empty(out / "report.md") and not list(out.glob("*.png"))


@needs_video
def test_render_command(untrained_run: pathlib.Path, tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch,
                        capsys: pytest.CaptureFixture[str]):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    video = tmp_path / "skills.mp4"
    code = main(["render", str(untrained_run / "model.zip"), "--level", "3", "--grid", "2", "--steps", "12",
                 "--out", str(video)])
    assert code == 0, capsys.readouterr().err
    assert _non_empty(video) and video.stat().st_size > 1000
    frame = tmp_path / "skills_frame.png"
    assert _non_empty(frame)
    from PIL import Image

    with Image.open(frame) as png:
        assert png.size[0] > 400 and png.size[1] > 250
    assert "video:" in capsys.readouterr().out


# ---------------------------------------------------------------------------------------------- bad input
def _not_hlsl_zip(tmp_path: pathlib.Path) -> str:
    path = tmp_path / "other.zip"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", "{}")
        archive.writestr("policy.pth", b"")
    return str(path)


@pytest.mark.parametrize(
    ("make_argv", "needle"),
    [
        (lambda tmp, run: ["train", "--env", "CartPol-mod", "--out", str(tmp / "x")], "did you mean 'CartPole-mod'"),
        (lambda tmp, run: ["report", str(run / "model.zip"), "--env", "NoSuchEnv-v9"], "unknown env id"),
        (lambda tmp, run: ["report", str(tmp / "missing.zip")], "no HLSL model"),
        (lambda tmp, run: ["render", str(tmp / "missing.zip")], "no HLSL model"),
        (lambda tmp, run: ["report", str(run / "run.json")], "not a zip file"),
        (lambda tmp, run: ["report", _not_hlsl_zip(tmp)], "not an HLSL model"),
        (lambda tmp, run: ["report", str(tmp)], "without a model.zip"),
        (lambda tmp, run: ["render", str(run / "model.zip"), "--level", "4"], "levels 1 to 3, not level 4"),
        (lambda tmp, run: ["render", str(run / "model.zip"), "--out", str(tmp / "x.gif")], ".mp4"),
        (lambda tmp, run: ["render", str(run / "model.zip"), "--grid", "0"], "positive integer"),
        (lambda tmp, run: ["train", "--schedule", "slow"], "invalid choice"),
        (lambda tmp, run: ["train", "--resume", "--force"], "not allowed"),
        (lambda tmp, run: ["frobnicate"], "invalid choice"),
        (lambda tmp, run: ["train", "--set", "bach_size=4", "--out", str(tmp / "x")], "did you mean 'batch_size'"),
        (lambda tmp, run: ["train", "--set", "free_bits.nats=-1", "--out", str(tmp / "x")], "nats must be > 0"),
        (lambda tmp, run: ["train", "--set", "schedule.n_cycles=1", "--schedule", "quick", "--out", str(tmp / "x")],
         "'default' schedule only"),
        (lambda tmp, run: ["train", "--extension", "free_bit", "--out", str(tmp / "x")], "did you mean 'free_bits'"),
        (lambda tmp, run: ["train", "--resume", "--out", str(run), "--set", "batch_size=4"], "continues one"),
    ],
)
def test_bad_input_is_one_line_on_stderr(make_argv, needle: str, untrained_run: pathlib.Path, tmp_path: pathlib.Path,
                                         capsys: pytest.CaptureFixture[str]):
    capsys.readouterr()
    code = main(make_argv(tmp_path, untrained_run))
    _assert_one_line_error(capsys, code, needle)


def test_help_exits_zero(capsys: pytest.CaptureFixture[str]):
    assert main(["--help"]) == 0
    assert "train" in capsys.readouterr().out
    assert main(["train", "--help"]) == 0
    assert "--resume" in capsys.readouterr().out


@pytest.mark.slow  # a fresh interpreter imports the package
def test_python_dash_m_help():
    env = {**os.environ, "PYGAME_HIDE_SUPPORT_PROMPT": "1"}
    result = subprocess.run([sys.executable, "-m", "sb3_hlsl", "--help"], capture_output=True, text=True, env=env,
                            timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    for command in ("train", "report", "render"):
        assert command in result.stdout


@pytest.mark.slow  # trains a run (with the composition guard)
def test_set_and_extension_reach_the_run_and_its_model(tmp_path: pathlib.Path, capsys) -> None:
    """``--set`` / ``--extension``: the settings land in run.json and in the trained model, extensions included."""
    from sb3_hlsl import HLSL
    from sb3_hlsl.extensions import CompositionGuard, FreeBits

    out = tmp_path / "set"
    argv = ["train", "--out", str(out), *TINY_TRAIN, "--no-report", "--set", "batch_size=4",
            "--set", "free_bits.nats=0.5", "--set", "free_bits.top_level=2", "--extension", "composition_guard"]
    assert main(argv) == 0, capsys.readouterr().err
    run = json.loads((out / "run.json").read_text())
    assert run["hlsl_kwargs"]["batch_size"] == 4
    # --extension names first, then the extensions --set names, each in the order given
    assert run["hlsl_kwargs"]["extensions"] == [{"name": "composition_guard"},
                                                {"name": "free_bits", "nats": 0.5, "top_level": 2}]
    model = HLSL.load(out / "model.zip")
    assert model.train_settings.batch_size == 4 and model.train_settings.grid_points_per_dim == 3
    assert model.extensions == [CompositionGuard(0.5), FreeBits(0.5, top_level=2)]
