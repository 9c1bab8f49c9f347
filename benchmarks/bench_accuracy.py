"""How close each float32 code path comes to float64: is the speed work only a change of rounding?

    python benchmarks/bench_accuracy.py

Training is chaotic: two runs whose arithmetic differs in the last bit part ways within a phase,
so a changed kernel cannot be judged by comparing one run with another. What can be judged is
accuracy. Each float32 path is compared with the same computation in float64 (the plain
autograd LSTM, ``foreach`` Adam): if the new paths are as close to float64 as the old ones, they
change rounding and nothing else, and any change in skill quality would have to show up as a
difference in distribution over seeds (``compare_quality.py``), not in any one run.

* (a) the recurrence alone (``ln_lstm_sequence``, both directions) at training sizes: relative
  error ||x32 - x64|| / ||x64|| of the output and of the largest-error parameter gradient;
* (b) the whole ELBO gradient of each level of the default hierarchy (batch 8, full-length
  trajectories as ``bench_model.py`` builds them), all of the level's parameters together;
* (c) 200 Adam steps on level 2's parameters, fed float64 gradients of (b) plus noise:
  relative error of the parameter change for the old ``foreach`` and the new fused kernel.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_lstm import sequence_args
from bench_model import make_model, training_batch

from sb3_hlsl.model import lstm
from sb3_hlsl.training.vae import elbo_terms, freeze_all_but

BACKENDS = ("reference", "python", "cpp")


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.double() - b).norm() / b.norm().clamp_min(1e-300))


def recurrence_errors(n: int, t: int, backends: tuple[str, ...]) -> dict[str, tuple[float, float]]:
    args64 = tuple(a.detach().double().requires_grad_() for a in sequence_args(n, t))
    weights = torch.randn(2, n, t, 12, generator=torch.Generator().manual_seed(2), dtype=torch.float64)

    def run(backend: str, args: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        lstm.set_lstm_backend(backend)
        out = lstm.ln_lstm_sequence(*args)
        return out.detach(), torch.autograd.grad((out * weights.to(out.dtype)).sum(), args)

    truth_out, truth_grads = run("reference", args64)
    result = {}
    for backend in backends:
        args32 = tuple(a.detach().float().requires_grad_() for a in args64)
        out, grads = run(backend, args32)
        result[backend] = (rel(out, truth_out), max(rel(g, r) for g, r in zip(grads, truth_grads)))
    return result


def elbo_gradient(model, level: int, batch, eps: torch.Tensor) -> torch.Tensor:  # type: ignore[no-untyped-def]
    params = [p for p in model.level_parameters(level) if p.requires_grad]
    terms = elbo_terms(model, level, batch, eps, True, 0.5)
    return torch.cat([g.reshape(-1) for g in torch.autograd.grad(terms.total, params)])


def as_double(batch):  # type: ignore[no-untyped-def]
    floats = {f.name: getattr(batch, f.name).double() for f in dataclasses.fields(batch)
              if isinstance(getattr(batch, f.name), torch.Tensor) and getattr(batch, f.name).is_floating_point()}
    return dataclasses.replace(batch, **floats)


def adam_errors(model, steps: int = 200) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """Relative error of the parameter change after ``steps`` Adam steps, per float32 implementation."""
    base = [p.detach().double().clone() for p in model.level_parameters(2)]
    gen = torch.Generator().manual_seed(3)
    grads = [[torch.randn(p.shape, generator=gen, dtype=torch.float64) * (0.1 + i % 3) for p in base]
             for i in range(steps)]

    def run(dtype: torch.dtype, **kind: bool) -> list[torch.Tensor]:
        params = [p.to(dtype).clone().requires_grad_() for p in base]
        optimiser = torch.optim.Adam(params, lr=5e-3, **kind)
        for step in grads:
            for p, g in zip(params, step):
                p.grad = g.to(dtype)
            optimiser.step()
        return [(p.detach().double() - b) for p, b in zip(params, base)]

    truth = torch.cat([d.reshape(-1) for d in run(torch.float64, foreach=True)])
    return {name: rel(torch.cat([d.reshape(-1) for d in run(torch.float32, **{name: True})]), truth)
            for name in ("foreach", "fused")}


def main() -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    torch.set_num_threads(1)
    built = lstm.cpp_extension() is not None
    backends = BACKENDS if built else BACKENDS[:2]
    print(f"torch {torch.__version__}, threads 1, C++ extension {'loaded' if built else 'NOT available'}")
    print("\n(a) recurrence, float32 against float64: relative error of the output / of the worst gradient")
    print(f"{'N':>4} {'T':>3} " + " ".join(f"{b:>24}" for b in backends))
    for n, t in ((8, 20), (8, 10), (80, 7)):
        errors = recurrence_errors(n, t, backends)
        print(f"{n:>4} {t:>3} " + " ".join(f"{errors[b][0]:>11.2e} / {errors[b][1]:>9.2e}" for b in backends))

    print("\n(b) the whole ELBO gradient of a level, float32 against float64: relative error")
    model32 = make_model(0)
    model64 = make_model(0).double()
    for level in (1, 2, 3):
        batch = training_batch(model32, level, 8, 0)
        eps = torch.randn(8, 2, generator=torch.Generator().manual_seed(0))
        for model in (model32, model64):
            freeze_all_but(model, level)
        lstm.set_lstm_backend("reference")
        truth = elbo_gradient(model64, level, as_double(batch), eps.double())
        cells = []
        for backend in backends:
            lstm.set_lstm_backend(backend)
            cells.append(f"{backend} {rel(elbo_gradient(model32, level, batch, eps), truth):.2e}")
        print(f"level {level}: " + ", ".join(cells))

    print("\n(c) 200 Adam steps of level 2's parameters, float32 against float64: relative error of the change")
    print(", ".join(f"{k} {v:.2e}" for k, v in adam_errors(make_model(0)).items()))
    lstm.set_lstm_backend("cpp")


if __name__ == "__main__":
    main()
