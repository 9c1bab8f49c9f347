"""The three LSTM backends side by side: the recurrence alone, and a whole VAE gradient step per level.

    python benchmarks/bench_lstm.py

Both parts alternate the backends inside one loop, so machine noise hits them alike; medians.

* (a) ``ln_lstm_sequence`` forward + backward, and forward without grad, at the sizes training
  uses (N sequences per direction of T steps, hidden 12): level 1 (8 x 20), the tops (8 x 10),
  the level-2/3 bottoms (80 x 7) and larger no-grad batches (selection, diagnostics).
* (b) one ELBO gradient step (forward, backward, clip, Adam) on a batch of 8 full-length
  trajectories of the default hierarchy, as ``bench_model.py`` builds them.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_model import make_model, training_batch

from sb3_hlsl.model import lstm
from sb3_hlsl.training.vae import elbo_terms, freeze_all_but, make_optimizer

BACKENDS = ("reference", "python", "cpp")


def sequence_args(n: int, t: int, h: int = 12) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(1)
    shapes = [((2, n, t, 4 * h), 0.0, 1.0), ((2, 4 * h, h), 0.0, 0.5), ((2, 1, 4, h), 1.0, 0.3),
              ((2, 1, 4, h), 0.0, 0.3), ((2, 1, h), 1.0, 0.3), ((2, 1, h), 0.0, 0.3)]
    return tuple((o + s * torch.randn(shape, generator=g)).requires_grad_() for shape, o, s in shapes)


def alternate(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            lstm.set_lstm_backend(name)
            t0 = time.perf_counter()
            fn()
            times[name].append(1e3 * (time.perf_counter() - t0))
    return {k: statistics.median(v[repeats // 5 :]) for k, v in times.items()}


def sequence_train_step(args: tuple[torch.Tensor, ...]) -> None:
    lstm.ln_lstm_sequence(*args).sum().backward()


def sequence_no_grad(args: tuple[torch.Tensor, ...]) -> None:
    with torch.no_grad():
        lstm.ln_lstm_sequence(*args)


def vae_step(model, level, data, optimizer, params, gen) -> None:  # type: ignore[no-untyped-def]
    terms = elbo_terms(model, level, data, torch.randn(8, 2, generator=gen), True, 0.5)
    optimizer.zero_grad(set_to_none=True)
    terms.total.backward()
    torch.nn.utils.clip_grad_value_(params, 100.0, foreach=True)
    torch.nn.utils.clip_grad_norm_(params, 500.0, foreach=True)
    optimizer.step()


def main() -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    torch.set_num_threads(1)
    built = lstm.cpp_extension() is not None
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, C++ extension "
          f"{'loaded' if built else 'NOT available'}, torch.compile: no")
    backends = BACKENDS if built else BACKENDS[:2]
    print("\n(a) the recurrence, both directions; ms")
    print(f"{'N':>5} {'T':>3} " + " ".join(f"{b + ' fwd+bwd':>18} {b + ' no-grad':>18}" for b in backends))
    for n, t in ((8, 20), (8, 10), (80, 7), (560, 7), (4000, 7)):
        args = sequence_args(n, t)
        repeats = 30 if n < 1000 else 8
        with_grad = alternate(dict.fromkeys(backends, partial(sequence_train_step, args)), repeats) if n <= 560 else {}
        without = alternate(dict.fromkeys(backends, partial(sequence_no_grad, args)), repeats)
        cells = " ".join(f"{with_grad.get(b, float('nan')):>18.2f} {without[b]:>18.2f}" for b in backends)
        print(f"{n:>5} {t:>3} {cells}")

    print("\n(b) one gradient step, batch 8 full-length trajectories; ms")
    model = make_model(0)
    for level in (1, 2, 3):
        data = training_batch(model, level, 8, 0)
        freeze_all_but(model, level)
        optimizer = make_optimizer(model, level, 5e-3)
        params = [p for group in optimizer.param_groups for p in group["params"]]
        gen = torch.Generator().manual_seed(0)
        step = partial(vae_step, model, level, data, optimizer, params, gen)
        result = alternate(dict.fromkeys(backends, step), 40)
        print(f"level {level}: " + ", ".join(f"{b} {ms:.2f}" for b, ms in result.items()))
    lstm.set_lstm_backend("cpp")


if __name__ == "__main__":
    main()
