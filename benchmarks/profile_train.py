"""Profile one training call per level: where a gradient step's time goes (ops vs Python/autograd overhead).

    python benchmarks/profile_train.py                    # one thread, 400 samples per level, top 15 ops
    python benchmarks/profile_train.py --lstm reference   # the same with the plain autograd LSTM

Per level it samples 400 full-length argmax trajectories of the default grid (a no-fall env, so
every row has the level's whole horizon: the largest inputs a step sees), then profiles ONE
``train_vae`` call over them (one epoch of batch-8 steps, the real code path: ELBO, backward,
clamp and norm clip, Adam) and the level's 400-skill argmax rollout from reset (the sampling an
iteration does). It prints the top ops by self CPU time and a split of the wall time:

* ``ops``: the self CPU time of every ATen op (the kernels and their own dispatch);
* ``overhead``: the rest of the wall time: Python, the autograd engine's bookkeeping and the
  profiler's own cost. A latency-bound step has a large overhead share.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch.profiler import ProfilerActivity, profile

from sb3_hlsl import HLSL
from sb3_hlsl.envs import BatchCartPoleMod
from sb3_hlsl.model import lstm
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.loss import LossShaping
from sb3_hlsl.training.settings import TrainSettings
from sb3_hlsl.training.vae import make_optimizer, train_vae

NO_FALL_THETA = 1e9


def profile_level(model: HLSL, level: int, samples: int, top: int) -> dict[str, float]:
    hierarchy = model.hierarchy
    settings = TrainSettings()
    grid = torch.from_numpy(latent_grid(settings.grid_points_per_dim, hierarchy.latent_dim))
    codes = grid[torch.arange(samples) % len(grid)]
    n_steps = hierarchy.config.primitive_pairs if level == 1 else None
    data, _ = rollout(hierarchy, level, codes, BatchCartPoleMod(samples, theta_threshold_radians=NO_FALL_THETA,
                                                                 seed=0), n_steps=n_steps)
    optimizer = make_optimizer(hierarchy, level, settings.learning_rate)
    generator = torch.Generator().manual_seed(0)
    kwargs = {"settings": settings, "shaping": LossShaping()}
    train_vae(hierarchy, level, data.select(range(16)), 1, "logistic", optimizer, generator, **kwargs)  # warm-up

    times = []
    for _ in range(3):  # unprofiled wall time of the same call
        t0 = time.perf_counter()
        train_vae(hierarchy, level, data, 1, "logistic", optimizer, generator, **kwargs)
        times.append(time.perf_counter() - t0)
    steps = -(-samples // settings.batch_size)
    step_ms = 1e3 * statistics.median(times) / steps

    env = BatchCartPoleMod(len(grid), seed=0)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        t0 = time.perf_counter()
        train_vae(hierarchy, level, data, 1, "logistic", optimizer, generator, **kwargs)
        t_train = time.perf_counter() - t0
        t0 = time.perf_counter()
        rollout(hierarchy, level, grid, env)
        t_sample = time.perf_counter() - t0
    events = prof.key_averages()
    ops_us = sum(e.self_cpu_time_total for e in events if e.key.startswith("aten::"))
    wall_us = 1e6 * (t_train + t_sample)
    print(f"\n=== level {level}: train_vae, {samples} samples ({steps} steps of batch {settings.batch_size}), "
          f"then a {len(grid)}-skill rollout ===")
    print(f"unprofiled gradient step: {step_ms:.2f} ms (median of 3 epochs)")
    print(f"profiled wall: train {1e3 * t_train:.0f} ms, sample {1e3 * t_sample:.0f} ms; "
          f"ops (ATen self CPU) {ops_us / wall_us:.0%}, overhead (Python, autograd, profiler) "
          f"{1 - ops_us / wall_us:.0%}; {sum(e.count for e in events if e.key.startswith('aten::')):,} op calls")
    print(events.table(sort_by="self_cpu_time_total", row_limit=top, max_name_column_width=36))
    return {"step_ms": step_ms, "ops_share": ops_us / wall_us}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=400, help="trajectories (or pair sets) per level")
    parser.add_argument("--top", type=int, default=15, help="ops listed per level")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    backends = getattr(lstm, "LSTM_BACKENDS", ("reference",))  # older checkouts (profiling "before") have one
    parser.add_argument("--lstm", choices=backends, default=backends[0], help="LSTM backend (default cpp)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if hasattr(lstm, "set_lstm_backend"):
        lstm.set_lstm_backend(args.lstm)
    built = args.lstm == "cpp" and lstm.cpp_extension() is not None
    note = f" (C++ extension built/loaded in {lstm._CPP.get('build_seconds', 0.0):.1f} s)" if built else ""
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, LSTM backend {args.lstm}{note}, "
          "torch.compile: no")
    model = HLSL("CartPole-mod", seed=0)
    summary = {level: profile_level(model, level, args.samples, args.top) for level in (1, 2, 3)}
    print("\nsummary: " + ", ".join(f"h{lv} step {r['step_ms']:.2f} ms (ops {r['ops_share']:.0%})"
                                     for lv, r in summary.items()))


if __name__ == "__main__":
    main()
