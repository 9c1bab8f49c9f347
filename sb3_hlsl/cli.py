"""The ``sb3-hlsl`` command line: train a skill hierarchy, report on it, render its skills.

::

    sb3-hlsl train  [--env CartPole-mod] [--seed 0] [--out runs/NAME] [--levels 3]
                    [--schedule default|quick] [--set FIELD=VALUE ...] [--extension NAME ...]
                    [--reference] [--resume] [--force] [--no-progress]
    sb3-hlsl train  --seeds 0 1 2 3 [--workers N] [--backend process|ray] [--ray-address ADDR]
                    [--select METRIC] [--out runs/NAME] [--resume] [--force] ...
    sb3-hlsl report MODEL.zip [--out DIR] [--grid 20] [--env ID]
    sb3-hlsl render MODEL.zip [--level L] [--grid 5] [--out FILE.mp4] [--steps N] [--fps 50]

``train`` is the main job: a run folder holds everything about one run (``run.json`` with its
settings, ``tb/`` TensorBoard logs, ``checkpoints/`` after every phase, ``model.zip``, and the
report), so a run is resumable and inspectable from its folder alone. A run of the default
schedule takes about 6-8 minutes on one core (the quick schedule well under one); an interrupt
(Ctrl-C) saves ``checkpoints/interrupted.zip`` and ``train --resume`` continues from it (or from
the last phase checkpoint). ``--set field=value`` sets any setting, schedule knob or extension
field (:mod:`sb3_hlsl.runs.overrides`). ``train --seeds``
trains one such folder per seed in parallel (:mod:`sb3_hlsl.runs.sweep`) and ranks them.

Errors a user can cause (unknown env, wrong model file, a missing level, an existing run folder)
are ONE line on stderr, ``sb3-hlsl: error: ...``, and exit code 2 -- never a traceback; a
diverged run exits 1, an interrupted one 130 (the shell convention for SIGINT).
:func:`main` returns the exit code instead of exiting, so tests can call it directly.
"""

from __future__ import annotations

import argparse
import difflib
import os
import pathlib
import shlex
import sys
import warnings
import zipfile
from collections.abc import Sequence
from typing import Any, NoReturn

from sb3_hlsl.evaluation.atlas import DEFAULT_ATLAS_POINTS
from sb3_hlsl.model.config import HierarchyConfig
from sb3_hlsl.runs.folder import (
    CHECKPOINTS,
    DEFAULT_ENV,
    MODEL_FILE,
    TENSORBOARD,
    RunFolderError,
    RunSpec,
    finish_run,
    open_run,
    read_run_file,
)
from sb3_hlsl.runs.overrides import add_override_arguments
from sb3_hlsl.training.diagnostics import DEFAULT_GRID_POINTS
from sb3_hlsl.training.schedule import QUICK_SETTINGS
from sb3_hlsl.training.settings import TrainSettings

__all__ = ["CLIError", "build_parser", "main"]

PROG = "sb3-hlsl"
#: exit codes
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class CLIError(Exception):
    """A problem the user can fix: printed as one line, ``sb3-hlsl: error: <message>``, exit code ``code``."""

    def __init__(self, message: str, code: int = EXIT_USAGE) -> None:
        super().__init__(message)
        self.code = code


class _Parser(argparse.ArgumentParser):
    """argparse that raises instead of printing usage + exiting, so every error is one line from :func:`main`."""

    def error(self, message: str) -> NoReturn:
        raise CLIError(f"{message} (see '{self.prog} --help')")


# ---------------------------------------------------------------------------------------------- parser
def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (``sb3-hlsl --help`` shows its subcommands)."""
    parser = _Parser(
        prog=PROG,
        description="HLSL: unsupervised hierarchical skill discovery for Stable-Baselines3.",
        epilog="Run 'sb3-hlsl COMMAND --help' for the options of a command.",
    )
    from sb3_hlsl.version import __version__

    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    train = sub.add_parser(
        "train",
        help="train a skill hierarchy (checkpoints, TensorBoard logs, model.zip and a report in one folder)",
        description="Train HLSL on an env. OUT gets run.json, tb/ (TensorBoard), checkpoints/ (after every "
        "phase), model.zip and the report (report.md, metrics.json, atlas and latent-map PNGs). "
        "Ctrl-C saves checkpoints/interrupted.zip; continue with --resume.",
    )
    train.add_argument("--env", default=None, help=f"Gymnasium env id (default {DEFAULT_ENV}; on --resume: the run's)")
    train.add_argument("--seed", type=int, default=None, help="random seed (default 0; on --resume: the run's)")
    train.add_argument("--out", default=None, help="run folder (default runs/hlsl-<env>-seed<seed>)")
    train.add_argument("--levels", type=_positive, default=HierarchyConfig().n_levels,
                       help="number of skill levels (default %(default)s; on --resume: the run's)")
    train.add_argument("--schedule", choices=("default", "quick"), default="default",
                       help="'default': the reference schedule (19 phases for 3 levels; long); 'quick': one "
                       "short iteration per phase (a minute: smoke tests and demos). On --resume: the run's")
    mode = train.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true",
                      help="continue the run in OUT from checkpoints/latest.zip or interrupted.zip (the newer)")
    mode.add_argument("--force", action="store_true", help="start over in an OUT that already holds a run")
    train.add_argument("--no-progress", action="store_true",
                       help="no progress bar; print one line per training iteration instead")
    sweep = train.add_argument_group(
        "several seeds (OUT/seed_<k>/ each a run folder; OUT/leaderboard.md; OUT/best/model.zip; OUT/tb/)")
    sweep.add_argument("--seeds", type=int, nargs="+", default=None, metavar="SEED",
                       help="train one run per seed, in parallel, and keep the best (instead of --seed)")
    sweep.add_argument("--workers", type=_positive, default=None,
                       help="seeds trained at once (default: the number of CPU cores; with Ray: as many as "
                       "the cluster's CPUs allow)")
    sweep.add_argument("--backend", choices=("process", "ray"), default="process",
                       help="'process': local worker processes (default); 'ray': Ray tasks, local or on a "
                       "cluster (pip install \"sb3-hlsl[ray]\")")
    sweep.add_argument("--ray-address", default=None, metavar="ADDR",
                       help="join a running Ray cluster (host:port of 'ray start --head', or 'auto'); "
                       "default: start Ray on this machine")
    sweep.add_argument("--select", default="score", metavar="METRIC",
                       help="rank seeds by METRIC, higher is better: 'score' (default; docs/scaling-out.md) "
                       "or level_<L>.<key>, e.g. level_3.travel_range")
    sweep.add_argument("--max-retries", type=int, default=2,
                       help="Ray backend: times a seed whose worker died is retried from its latest checkpoint "
                       "(default %(default)s)")
    add_override_arguments(train)
    adv = train.add_argument_group("advanced (small values make fast smoke runs)")
    adv.add_argument("--grid-points", type=_positive, default=None,
                     help=f"training grid points per latent dimension (default {TrainSettings().grid_points_per_dim}; "
                     f"quick schedule {QUICK_SETTINGS['grid_points_per_dim']})")
    adv.add_argument("--report-grid", type=_positive, default=DEFAULT_GRID_POINTS,
                     help="metrics grid points per latent dimension of the final report (default %(default)s)")
    adv.add_argument("--atlas-grid", type=_positive, default=DEFAULT_ATLAS_POINTS,
                     help="atlas grid points per latent dimension (default %(default)s)")
    adv.add_argument("--no-report", action="store_true",
                     help="skip the report at the end (with --seeds: numbers only, which rank the seeds)")
    train.set_defaults(handler=_cmd_train)

    report = sub.add_parser(
        "report",
        help="skill metrics per level, a skill atlas and latent maps of a saved model",
        description="Measure every level of a saved model (one argmax rollout per grid skill from reset) and "
        "write report.md, metrics.json, atlas_level<L>.png and latent_map_level<L>.png.",
    )
    report.add_argument("model", metavar="MODEL.zip", help="an HLSL model zip (or a run folder holding model.zip)")
    report.add_argument("--out", default=None, help="output folder (default: the model's folder)")
    report.add_argument("--grid", type=_positive, default=DEFAULT_GRID_POINTS,
                        help="grid points per latent dimension (default %(default)s)")
    report.add_argument("--atlas-grid", type=_positive, default=DEFAULT_ATLAS_POINTS,
                        help="atlas grid points per latent dimension (default %(default)s)")
    report.add_argument("--env", default=None,
                        help="env to measure in (default: the run's env from run.json, else the env the model "
                             f"was trained on, else {DEFAULT_ENV})")
    report.add_argument("--seed", type=int, default=0, help="reset seed of the rollouts (default 0)")
    report.add_argument("--no-images", action="store_true", help="numbers only (no Matplotlib needed)")
    report.set_defaults(handler=_cmd_report)

    render = sub.add_parser(
        "render",
        help="an mp4 of a grid of skills side by side (plus a PNG of its last frame)",
        description="Run a grid of one level's skills from reset in the evaluation env and write an mp4 with "
        "one labelled tile per skill (frozen, red, when it falls), and FILE_frame.png.",
    )
    render.add_argument("model", metavar="MODEL.zip", help="an HLSL model zip (or a run folder holding model.zip)")
    render.add_argument("--level", type=_positive, default=None, help="skill level (default: the top level)")
    render.add_argument("--grid", type=_positive, default=5, help="tiles per latent dimension (default 5)")
    render.add_argument("--out", default=None,
                        help="mp4 file (default: skills_level<L>.mp4 next to the model)")
    render.add_argument("--steps", type=_positive, default=None,
                        help="steps to run (default: the level's horizon, at least 2 s of video)")
    render.add_argument("--fps", type=_positive, default=50, help="frames per second (default 50, real time)")
    render.add_argument("--env", default=None,
                        help="env to render in (default: CartPole-mod-eval for CartPole-mod models, else the "
                        "model's own env)")
    render.add_argument("--seed", type=int, default=0, help="reset seed (default 0)")
    render.set_defaults(handler=_cmd_render)
    return parser


# ---------------------------------------------------------------------------------------------- helpers
def _quiet_imports() -> None:
    """Keep third-party chatter (pygame's banner, tqdm's experimental warning) out of the terminal."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        from tqdm import TqdmExperimentalWarning

        warnings.filterwarnings("ignore", category=TqdmExperimentalWarning)
    except ImportError:
        pass


def _check_env_id(env_id: str) -> None:
    """Refuse unknown env ids up front, with a suggestion, instead of a Gymnasium traceback mid-run."""
    import gymnasium as gym

    import sb3_hlsl.envs  # noqa: F401  (registers CartPole-mod)

    try:
        gym.spec(env_id)
    except gym.error.Error:
        close = difflib.get_close_matches(env_id, list(gym.registry), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise CLIError(f"unknown env id {env_id!r}{hint}") from None


def _model_run_info(model_path: pathlib.Path) -> dict[str, Any]:
    """run.json of the run a model belongs to: next to it (model.zip) or one up (checkpoints/*.zip)."""
    return read_run_file(model_path.parent) or read_run_file(model_path.parent.parent)


def _resolve_model(text: str) -> pathlib.Path:
    """A model zip path (a run folder means its model.zip), checked to be an HLSL zip."""
    from sb3_hlsl.hlsl.hlsl import check_hlsl_zip

    path = pathlib.Path(text)
    if path.is_dir():
        if not (path / "model.zip").is_file():
            raise CLIError(f"{text!r} is a folder without a model.zip")
        path = path / "model.zip"
    elif not path.exists() and path.suffix == "" and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    try:
        check_hlsl_zip(path)
    except (FileNotFoundError, ValueError, zipfile.BadZipFile) as err:
        raise CLIError(str(err)) from None
    return path


def _load_model(path: pathlib.Path, env: Any = None, **kwargs: Any) -> Any:
    """HLSL.load with SB3's failures (a damaged or incompatible zip, a space mismatch) as one-line errors."""
    from sb3_hlsl.hlsl.hlsl import HLSL

    try:
        return HLSL.load(path, env=env, **kwargs)
    except (ValueError, KeyError, RuntimeError, zipfile.BadZipFile, EOFError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CLIError(f"cannot load {str(path)!r}: {first}") from None


def _check_env_fits(model: Any, env_id: str) -> None:
    """The env must give the observations and actions the model was trained on."""
    import gymnasium as gym

    env = gym.make(env_id)
    try:
        if env.observation_space.shape != model.observation_space.shape or env.action_space != model.action_space:
            raise CLIError(
                f"env {env_id!r} (observations {env.observation_space.shape}, actions {env.action_space}) does not "
                f"fit the model (observations {model.observation_space.shape}, actions {model.action_space})"
            )
    finally:
        env.close()


def _check_level(model: Any, level: int, model_path: pathlib.Path) -> None:
    if not 1 <= level <= model.n_levels:
        raise CLIError(f"{str(model_path)!r} has levels 1 to {model.n_levels}, not level {level}")


def _print_report(report: Any) -> None:
    from sb3_hlsl.evaluation.report import expressivity_table, metrics_table, repertoire_table

    print(metrics_table(report.metrics))
    repertoire = repertoire_table(report.metrics)
    if repertoire:
        print(f"\nskill repertoire:\n{repertoire}")
    expressivity = expressivity_table(report.metrics)
    if expressivity:
        print(f"\nskill expressivity (planner return as a share of the primitive planner's):\n{expressivity}")
    for note in report.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"report: {report.markdown_path}  (metrics: {report.metrics_path})")


# ---------------------------------------------------------------------------------------------- train
def _progress_available() -> bool:
    import importlib.util

    return all(importlib.util.find_spec(name) is not None for name in ("tqdm", "rich"))


def _run_spec(args: argparse.Namespace, env_id: str, seed: int) -> RunSpec:
    from sb3_hlsl.runs.overrides import OverrideError, apply_overrides, starting_extensions

    base: dict[str, Any] = {"n_levels": args.levels, "schedule": args.schedule}
    if args.grid_points is not None:
        base["grid_points_per_dim"] = args.grid_points
    # The env's recipe, resolved here so that run.json names what trains and --set edits it.
    base["extensions"] = starting_extensions(env_id, args.levels, args.schedule, args.reference)
    try:
        hlsl_kwargs = apply_overrides(base, args.overrides, args.extensions)
    except OverrideError as err:
        raise CLIError(str(err)) from None
    return RunSpec(env_id=env_id, seed=seed, hlsl_kwargs=hlsl_kwargs, report=not args.no_report or bool(args.seeds),
                   images=not args.no_report, report_grid=args.report_grid, atlas_grid=args.atlas_grid)


def _cmd_train(args: argparse.Namespace) -> int:
    from sb3_hlsl.runs.sweep import holds_sweep, read_sweep_file

    if args.resume and (args.overrides or args.extensions or args.reference):
        raise CLIError("--set, --extension and --reference start a run; --resume continues one with its own "
                       "settings: drop them, "
                       "or start over with --force")
    if args.seeds is None and args.resume and args.out is not None and holds_sweep(args.out):
        args.seeds = read_sweep_file(args.out).get("seeds") or None  # --resume of a sweep: its own seeds
    if args.seeds is not None:
        return _cmd_train_seeds(args)
    from sb3_hlsl.hlsl.callbacks import IterationPrinter
    from sb3_hlsl.hlsl.hlsl import TrainingDivergedError

    # On --resume with --out, the run's own env and seed (run.json) are the defaults.
    info = read_run_file(args.out) if args.resume and args.out is not None else {}
    env_id = args.env or info.get("env") or DEFAULT_ENV
    seed = args.seed if args.seed is not None else int(info.get("seed", 0))
    safe_env = env_id.replace("/", "_").replace(":", "_")
    out = pathlib.Path(args.out) if args.out is not None else pathlib.Path("runs") / f"hlsl-{safe_env}-seed{seed}"
    _check_env_id(env_id)
    if holds_sweep(out):
        raise CLIError(f"{str(out)!r} holds a multi-seed run (seed_*/ folders): continue it with "
                       f"'{PROG} train --out {shlex.quote(str(out))} --resume', or pick another --out")
    spec = _run_spec(args, env_id, seed)
    try:
        model = open_run(out, spec, resume=args.resume, force=args.force, log=lambda line: print(line, flush=True))
    except RunFolderError as err:
        raise CLIError(str(err)) from None
    if not args.resume:
        print(f"follow it with: tensorboard --logdir {shlex.quote(str(out / TENSORBOARD))}", flush=True)

    progress = not args.no_progress and _progress_available()
    if not args.no_progress and not progress:
        print("note: no progress bar (needs tqdm and rich: pip install \"sb3-hlsl[extra]\")", file=sys.stderr)
    try:
        if not model.trainer.done:
            model.learn(
                callback=None if progress else IterationPrinter(),
                progress_bar=progress,
                reset_num_timesteps=not args.resume,
            )
    except KeyboardInterrupt:
        again = f"{PROG} train --out {shlex.quote(str(out))} --resume"
        print(f"{PROG}: interrupted; {out / CHECKPOINTS / 'interrupted.zip'} holds the last completed iteration. "
              f"Resume with: {again}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except TrainingDivergedError as err:
        raise CLIError(f"training diverged: {str(err).splitlines()[0]}", EXIT_FAILED) from None

    model_file = out / MODEL_FILE
    try:
        outcome = finish_run(model, out, spec)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted while writing the report; the model is saved: "
              f"{PROG} report {shlex.quote(str(model_file))}", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"model: {model_file}  ({model.num_timesteps} env steps)", flush=True)
    if outcome.report is not None:
        _print_report(outcome.report)
    return EXIT_OK


def _cmd_train_seeds(args: argparse.Namespace) -> int:
    from sb3_hlsl.runs.sweep import SweepError, train_seeds

    if args.seed is not None:
        raise CLIError("give either --seed (one run) or --seeds (several), not both")
    info: dict[str, Any] = {}
    if args.resume and args.out is not None:
        from sb3_hlsl.runs.sweep import read_sweep_file

        info = read_sweep_file(args.out)
    env_id = args.env or info.get("env") or DEFAULT_ENV
    safe_env = env_id.replace("/", "_").replace(":", "_")
    out = pathlib.Path(args.out) if args.out is not None else pathlib.Path("runs") / f"hlsl-{safe_env}-seeds"
    _check_env_id(env_id)
    spec = _run_spec(args, env_id, 0)
    progress = "bars" if not args.no_progress and _progress_available() and sys.stderr.isatty() else "lines"
    try:
        board, _ = train_seeds(
            spec, args.seeds, out, backend=args.backend, workers=args.workers, ray_address=args.ray_address,
            select=args.select, resume=args.resume, force=args.force, progress=progress,
            max_retries=args.max_retries, load_best=False,
        )
    except SweepError as err:
        raise CLIError(str(err), err.code) from None
    except KeyboardInterrupt:
        again = f"{PROG} train --seeds {' '.join(map(str, args.seeds))} --out {shlex.quote(str(out))} --resume"
        print(f"{PROG}: interrupted; every seed kept its checkpoints. Resume with: {again}", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(board.markdown_table())
    print(f"leaderboard: {out / 'leaderboard.md'}", flush=True)
    if board.best is not None:
        print(f"best: seed {board.best.seed} -> {out / 'best' / MODEL_FILE}", flush=True)
    if board.failed:
        again = f"{PROG} train --seeds {' '.join(map(str, args.seeds))} --out {shlex.quote(str(out))} --resume"
        print(f"{PROG}: {len(board.failed)} of {len(board.records)} seeds did not finish "
              f"({', '.join(str(r.seed) for r in board.failed)}); re-run them with: {again}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


# ---------------------------------------------------------------------------------------------- report
def _cmd_report(args: argparse.Namespace) -> int:
    from sb3_hlsl.evaluation.report import write_report

    path = _resolve_model(args.model)
    model = _load_model(path)
    env_id = args.env or _model_run_info(path).get("env") or getattr(model, "train_env_id", None) or DEFAULT_ENV
    _check_env_id(env_id)
    _check_env_fits(model, env_id)
    out = pathlib.Path(args.out) if args.out is not None else path.parent
    report = write_report(model.hierarchy, out, env_id, model_path=path, grid_points=args.grid,
                          atlas_points=args.atlas_grid, seed=args.seed, images=not args.no_images,
                          extensions=model.extensions_config)
    _print_report(report)
    return EXIT_OK


# ---------------------------------------------------------------------------------------------- render
def _cmd_render(args: argparse.Namespace) -> int:
    from gymnasium.error import DependencyNotInstalled

    from sb3_hlsl.evaluation.video import default_steps, skill_video, video_env_id

    path = _resolve_model(args.model)
    model = _load_model(path)
    env_id = args.env or video_env_id(_model_run_info(path).get("env") or getattr(model, "train_env_id", None))
    _check_env_id(env_id)
    _check_env_fits(model, env_id)
    level = args.level if args.level is not None else model.n_levels
    _check_level(model, level, path)
    out = pathlib.Path(args.out) if args.out is not None else path.parent / f"skills_level{level}.mp4"
    if out.suffix.lower() != ".mp4":
        raise CLIError(f"--out must be an .mp4 file, got {str(out)!r}")
    steps = args.steps if args.steps is not None else default_steps(model.hierarchy, level, args.fps)
    n_tiles = args.grid ** min(model.hierarchy.latent_dim, 2)
    print(f"rendering {steps + 1} frames of {n_tiles} level-{level} skills in {env_id} ...", flush=True)
    try:
        result = skill_video(model.hierarchy, level, out, env_id=env_id, points_per_dim=args.grid,
                             steps=steps, fps=args.fps, seed=args.seed)
    except DependencyNotInstalled as err:
        raise CLIError(str(err), EXIT_FAILED) from None
    except ValueError as err:
        raise CLIError(str(err)) from None
    fell = int((result.lengths < result.n_frames - 1).sum())
    print(f"video: {result.video}  ({result.n_frames} frames at {args.fps} fps, {result.size[0]}x{result.size[1]}, "
          f"{len(result.lengths)} skills, {fell} fell)")
    print(f"frame: {result.frame}")
    return EXIT_OK


# ---------------------------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 failed, 2 bad input, 130 interrupted)."""
    _quiet_imports()
    parser = build_parser()
    try:
        args = parser.parse_args(None if argv is None else list(argv))
    except CLIError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return err.code
    except SystemExit as exc:  # --help / --version
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USAGE
    if getattr(args, "handler", None) is None:
        parser.print_help()
        return EXIT_USAGE
    if "OMP_NUM_THREADS" not in os.environ:
        import torch

        # The work is small sequential steps: one thread is as fast and leaves the machine usable.
        torch.set_num_threads(1)
    try:
        return int(args.handler(args))
    except CLIError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return err.code
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
