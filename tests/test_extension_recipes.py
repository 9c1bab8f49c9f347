"""The env's recipe: CartPole-mod's default schedule trains with the guard and the best phase unless told otherwise."""

from __future__ import annotations

import json
import pathlib

import pytest
from conftest import ONE_ITERATION_SCHEDULE

from sb3_hlsl import HLSL
from sb3_hlsl.cli import build_parser, main
from sb3_hlsl.extensions import (
    CARTPOLE_MOD_RECIPE,
    BestPhase,
    CompositionGuard,
    FreeBits,
    recipe_applies,
    recommended_extensions,
)
from sb3_hlsl.training.schedule import ScheduleConfig

RECIPE = [CompositionGuard(measure="both"), BestPhase(survival=True)]


def test_the_recipe_is_the_guard_on_both_measures_and_the_best_phase_with_survival() -> None:
    assert recommended_extensions("CartPole-mod") == RECIPE
    assert [c["name"] for c in CARTPOLE_MOD_RECIPE] == ["composition_guard", "best_phase"]


@pytest.mark.parametrize(
    ("env", "n_levels", "schedule", "applies"),
    [
        ("CartPole-mod", 3, "default", True),
        ("CartPole-mod", 2, "default", True),
        ("CartPole-mod", 3, ScheduleConfig("default", n_cycles=1), True),
        ("CartPole-mod", 3, {"name": "default", "n_level2_cycles": 0}, True),
        ("CartPole-mod", 1, "default", False),  # no upper level to guard or score
        ("CartPole-mod", 3, "quick", False),  # measured on the default schedule only
        ("CartPole-mod", 3, ONE_ITERATION_SCHEDULE, False),  # a list of phases: the user's own schedule
        ("CartPole-v1", 3, "default", False),  # no planner tasks
        ("Pendulum-v1", 3, "default", False),
        (None, 3, "default", False),
    ],
)
def test_the_recipe_applies_where_it_was_measured(env, n_levels, schedule, applies) -> None:
    assert recipe_applies(env, n_levels, schedule) is applies
    assert recommended_extensions(env, n_levels, schedule) == (RECIPE if applies else [])


def test_hlsl_trains_the_recipe_by_default_and_the_paper_with_none() -> None:
    model = HLSL("CartPole-mod", seed=0)  # construct only: the default schedule is long
    assert model.extensions == RECIPE
    assert model.extensions_config == [e.config() for e in RECIPE]
    for reference in (None, []):
        assert HLSL("CartPole-mod", seed=0, extensions=reference).extensions == []
    assert HLSL("CartPole-mod", schedule="quick", seed=0).extensions == []
    assert HLSL("CartPole-v1", seed=0).extensions == []
    # an explicit list replaces the recipe; adding to it is spelled out
    assert HLSL("CartPole-mod", seed=0, extensions=[FreeBits(1.0)]).extensions == [FreeBits(1.0)]
    added = HLSL("CartPole-mod", seed=0, extensions=[*recommended_extensions("CartPole-mod"), FreeBits(1.0)])
    assert added.extensions == [*RECIPE, FreeBits(1.0)]


def test_a_wrong_extensions_string_names_the_choices() -> None:
    with pytest.raises(ValueError, match=r"'recommended' .* None .* or a list of extensions, got 'recomended'"):
        HLSL("CartPole-mod", extensions="recomended")


def test_a_saved_model_keeps_the_extensions_it_was_built_with(tmp_path: pathlib.Path) -> None:
    HLSL("CartPole-mod", seed=0).save(tmp_path / "recipe.zip")
    HLSL("CartPole-mod", seed=0, extensions=None).save(tmp_path / "reference.zip")
    assert HLSL.load(tmp_path / "recipe.zip").extensions == RECIPE
    assert HLSL.load(tmp_path / "reference.zip").extensions == []  # loading never adds the recipe


def _cli_extensions(*argv: str, env: str = "CartPole-mod") -> list[dict]:
    from sb3_hlsl.cli import _run_spec

    args = build_parser().parse_args(["train", *argv])
    return _run_spec(args, env, 0).hlsl_kwargs["extensions"]


def test_the_command_line_starts_from_the_recipe_and_edits_it() -> None:
    configs = [e.config() for e in RECIPE]
    assert _cli_extensions() == configs
    assert _cli_extensions("--schedule", "quick") == []
    assert _cli_extensions(env="CartPole-v1") == []
    edited = _cli_extensions("--set", "best_phase.survival=false")
    assert [c["name"] for c in edited] == ["composition_guard", "best_phase"]  # the guard stays
    assert edited[0]["measure"] == "both" and edited[1]["survival"] is False
    added = _cli_extensions("--extension", "free_bits")
    assert added == [*configs, {"name": "free_bits"}]


def test_reference_starts_from_the_papers_algorithm() -> None:
    assert _cli_extensions("--reference") == []
    assert _cli_extensions("--reference", "--extension", "best_phase") == [{"name": "best_phase"}]
    assert _cli_extensions("--reference", "--set", "free_bits.nats=0.5") == [{"name": "free_bits", "nats": 0.5}]


def test_resume_rejects_reference(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--resume", "--reference", "--out", str(tmp_path / "x")]) == 2
    assert "--reference start a run" in capsys.readouterr().err


def test_a_quick_run_folder_names_no_extensions(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "quick"
    argv = ["train", "--out", str(out), "--schedule", "quick", "--grid-points", "3", "--no-report", "--no-progress",
            "--set", "primitive_random_sequences=16", "--set", "bootstrap_buffer=60"]
    assert main(argv) == 0, capsys.readouterr().err
    assert "extensions: none, the paper's algorithm" in capsys.readouterr().out
    assert json.loads((out / "run.json").read_text())["hlsl_kwargs"]["extensions"] == []


def test_the_report_names_the_extensions_a_model_trained_with(tmp_path: pathlib.Path) -> None:
    from conftest import tiny_model

    from sb3_hlsl.evaluation.report import describe_extensions, write_report

    recipe = describe_extensions([e.config() for e in RECIPE])
    assert recipe == "composition_guard (measure=both), best_phase (survival=True)"
    assert describe_extensions([]) == "no extensions (the paper's algorithm)"
    assert describe_extensions([{"name": "not_imported_here", "k": 1}]) == "not_imported_here (k=1)"
    model = tiny_model(extensions=[FreeBits(0.5)])
    report = write_report(model.hierarchy, tmp_path, "CartPole-mod", grid_points=2, atlas_points=2, images=False,
                          repertoire=False, expressivity=False, coverage=False, extensions=model.extensions_config)
    assert report.metrics["extensions"] == [FreeBits(0.5).config()]
    assert "- trained with: free_bits (nats=0.5)" in report.markdown_path.read_text()
    bare = write_report(model.hierarchy, tmp_path / "bare", "CartPole-mod", grid_points=2, atlas_points=2,
                        images=False, repertoire=False, expressivity=False, coverage=False)
    assert bare.metrics["extensions"] is None and "trained with" not in bare.markdown_path.read_text()
