"""Speed of the skill hierarchy on CPU: batched hierarchical rollouts and VAE training steps.

HLSL's run time is spent in two places (docs/algorithm.md, section 7): argmax rollouts of 400-1600
skills for 70 / 490 steps (skill selection, data sets, diagnostics) and ~10^4 batch-8 gradient steps
per level, which are latency-bound. This script measures both with the default 3-level hierarchy on
CartPole-mod:

(a) rollout throughput (env-steps/s, counting only valid steps, ``batch.n_steps``) of level-2 and
    level-3 argmax rollouts at B = 400 and 1600, for two env variants:
    "fresh model": the normal 45-degree limit, where an untrained model drops most poles within
    ~20 steps (the rollout stops early once every copy has fallen), and "no-fall": an angle limit of
    1e9 rad so every copy runs the full horizon -- the worst case of a trained model;
(b) the wall time of the 400-skill level-3 no-fall rollout (196,000 steps), target < 2 s;
(c) the time of one training step (encode -> reparameterised z -> teacher-forced ``log_probs`` ->
    loss = -sum log p + KL -> backward -> element-wise clamp + norm clip -> Adam step) at batch 8
    for levels 1 (20 pairs), 2 (70 steps) and 3 (490 steps), with only that level's parameters
    trainable, median over the measured steps after a warm-up; target < 30 ms at level 3.

Torch runs single-threaded by default (``--threads``), as the reference does for h2/h3 and as the
2-core training machines require. Usage: ``python benchmarks/bench_model.py [--repeats N]
[--train-steps N] [--sizes 400 1600]`` (the defaults take well under two minutes).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sb3_hlsl.envs import BatchCartPoleMod  # noqa: E402
from sb3_hlsl.model import SkillHierarchy, lstm  # noqa: E402
from sb3_hlsl.sampling.data import TrajectoryBatch  # noqa: E402
from sb3_hlsl.sampling.rollout import rollout  # noqa: E402
from sb3_hlsl.sampling.selection import latent_grid  # noqa: E402
from sb3_hlsl.training.loss import LossShaping  # noqa: E402
from sb3_hlsl.training.settings import TrainSettings  # noqa: E402
from sb3_hlsl.training.vae import make_optimizer, train_vae  # noqa: E402

#: targets from the task description (one core)
ROLLOUT_TARGET_S = 2.0  # 400 level-3 skills, full length
TRAIN_TARGET_MS = 6.0  # one level-3 training step, batch 8 (the training-speed issue's target)
NO_FALL_THETA = 1e9  # an angle limit no pole reaches: every rollout runs its full horizon


def make_model(seed: int) -> SkillHierarchy:
    """The default (paper-sized) 3-level hierarchy for CartPole-mod: 4-d observations without x, 2 actions."""
    torch.manual_seed(seed)
    return SkillHierarchy(4, 2, (1, 2, 3))


def skills_for(b: int, seed: int) -> torch.Tensor:
    """The selection grid (docs/algorithm.md, section 3.1) when B is a square (400 = 20^2, 1600 = 40^2).

    Otherwise B codes drawn from N(0, I).
    """
    side = math.isqrt(b)
    if side * side == b:
        return torch.from_numpy(latent_grid(side, 2))
    return torch.randn(b, 2, generator=torch.Generator().manual_seed(seed))


def make_env(b: int, no_fall: bool, seed: int) -> BatchCartPoleMod:
    if no_fall:
        return BatchCartPoleMod(b, theta_threshold_radians=NO_FALL_THETA, seed=seed)
    return BatchCartPoleMod(b, seed=seed)


def bench_rollout(
    model: SkillHierarchy, level: int, b: int, no_fall: bool, repeats: int, seed: int
) -> tuple[int, float]:
    """(valid env steps of one rollout, median wall seconds) of a B-skill argmax rollout from reset."""
    env = make_env(b, no_fall, seed)
    skills = skills_for(b, seed)
    rollout(model, level, skills, env)  # warm-up (allocator, first-call overheads)
    times, steps = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        batch, _ = rollout(model, level, skills, env)
        times.append(time.perf_counter() - t0)
        steps = batch.n_steps
    return steps, statistics.median(times)


def training_batch(model: SkillHierarchy, level: int, batch_size: int, seed: int) -> TrajectoryBatch:
    """Full-length argmax trajectories (no-fall env) of random skills: the largest inputs a step sees."""
    env = make_env(batch_size, True, seed)
    skills = torch.randn(batch_size, 2, generator=torch.Generator().manual_seed(seed))
    n_steps = model.config.primitive_pairs if level == 1 else None
    batch, _ = rollout(model, level, skills, env, n_steps=n_steps)
    return batch


def bench_train_step(
    model: SkillHierarchy, level: int, batch_size: int, steps: int, warmup: int, seed: int
) -> tuple[float, float]:
    """(median ms, min ms) of one gradient step of level ``level``: ``train_vae`` itself, one epoch at a time.

    The real training call (ELBO, backward, clamp and norm clip, fused Adam, the cached frozen
    encoder stages at level >= 3) over ``batch_size * steps`` full-length trajectories; each of
    ``5`` timed epochs gives one per-step time.
    """
    settings = TrainSettings(batch_size=batch_size)
    data = training_batch(model, level, batch_size * steps, seed)
    optimiser = make_optimizer(model, level, settings.learning_rate)
    gen = torch.Generator().manual_seed(seed)
    kwargs = {"settings": settings, "shaping": LossShaping()}
    train_vae(model, level, data.select(range(batch_size * max(warmup, 1))), 1, "logistic", optimiser, gen, **kwargs)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        train_vae(model, level, data, 1, "logistic", optimiser, gen, **kwargs)
        times.append((time.perf_counter() - t0) / steps)
    model.requires_grad_(True)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[400, 1600], help="rollout batch sizes B")
    parser.add_argument("--repeats", type=int, default=5, help="timed rollouts per configuration (median)")
    parser.add_argument("--train-steps", type=int, default=50, help="timed training steps per level (median)")
    parser.add_argument("--warmup", type=int, default=5, help="untimed training steps first")
    parser.add_argument("--batch-size", type=int, default=8, help="training batch size")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lstm", choices=lstm.LSTM_BACKENDS, default="cpp", help="LSTM backend (default cpp)")
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    lstm.set_lstm_backend(args.lstm)
    built = args.lstm == "cpp" and lstm.cpp_extension() is not None
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "n/a"
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} | cpu_count={os.cpu_count()} "
        f"affinity={affinity} | python {platform.python_version()} | torch {torch.__version__} "
        f"| numpy {np.__version__} | torch threads={torch.get_num_threads()} | LSTM backend {args.lstm}"
        f"{' (C++ extension loaded)' if built else ''} | torch.compile: no"
    )
    model = make_model(args.seed)
    t_start = time.perf_counter()

    print("\n(a) argmax rollouts from reset, default 3-level hierarchy, BatchCartPoleMod")
    print(f"{'level':>5} {'B':>6} {'variant':>12} {'horizon':>7} {'env steps':>10} {'wall s':>8} {'steps/s':>11}")
    level3_400 = None
    for level in (2, 3):
        for b in args.sizes:
            for no_fall in (False, True):
                steps, wall = bench_rollout(model, level, b, no_fall, args.repeats, args.seed)
                variant = "no-fall" if no_fall else "fresh model"
                print(
                    f"{level:>5} {b:>6} {variant:>12} {model.horizon(level):>7} {steps:>10,} {wall:>8.3f} "
                    f"{steps / wall:>11,.0f}"
                )
                if level == 3 and b == 400 and no_fall:
                    level3_400 = (steps, wall)

    print("\n(b) 400-skill level-3 argmax rollout, no-fall (full length)")
    if level3_400 is None:
        steps, wall = bench_rollout(model, 3, 400, True, args.repeats, args.seed)
    else:
        steps, wall = level3_400
    verdict = "OK" if wall < ROLLOUT_TARGET_S else "SLOWER THAN TARGET"
    print(f"    {steps:,} env steps in {wall:.3f} s (target < {ROLLOUT_TARGET_S:.0f} s): {verdict}")

    print(
        f"\n(c) training step (train_vae: forward + backward + clip + Adam), batch {args.batch_size}, "
        f"median over 5 epochs of {args.train_steps} steps"
    )
    print(f"{'level':>5} {'sequence':>9} {'median ms':>10} {'min ms':>8}")
    level3_ms = math.nan
    for level in (1, 2, 3):
        length = model.config.primitive_pairs if level == 1 else model.horizon(level)
        median_ms, min_ms = bench_train_step(model, level, args.batch_size, args.train_steps, args.warmup, args.seed)
        print(f"{level:>5} {length:>9} {median_ms:>10.2f} {min_ms:>8.2f}")
        if level == 3:
            level3_ms = median_ms
    verdict = "OK" if level3_ms < TRAIN_TARGET_MS else "SLOWER THAN TARGET"
    print(f"    level 3: {level3_ms:.2f} ms per step (target < {TRAIN_TARGET_MS:.0f} ms): {verdict}")
    print(f"\ntotal benchmark time: {time.perf_counter() - t_start:.1f} s")


if __name__ == "__main__":
    main()
