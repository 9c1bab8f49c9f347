"""Pieces of the trainer's resumable state: generators as plain values, frozen model copies."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from sb3_hlsl.model.hierarchy import SkillHierarchy

__all__ = ["frozen_copy", "rng_from_tensors", "rng_to_tensors"]


def frozen_copy(hierarchy: SkillHierarchy) -> SkillHierarchy:
    """A deep copy in eval mode with no gradients: the "old model" of warm-ups and bootstrapping."""
    old = copy.deepcopy(hierarchy)
    old.eval()
    for p in old.parameters():
        p.requires_grad_(False)
    return old


def rng_to_tensors(rng: np.random.Generator) -> dict[str, Any]:
    """A PCG64 generator's state as plain values (its 128-bit integers as strings)."""
    state = rng.bit_generator.state
    if state["bit_generator"] != "PCG64":
        raise ValueError("only PCG64 generators can be saved")
    inner = state["state"]
    return {
        "state": str(inner["state"]),
        "inc": str(inner["inc"]),
        "has_uint32": int(state["has_uint32"]),
        "uinteger": int(state["uinteger"]),
    }


def rng_from_tensors(rng: np.random.Generator, saved: dict[str, Any]) -> None:
    """Restore :func:`rng_to_tensors` into ``rng``."""
    rng.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": int(saved["state"]), "inc": int(saved["inc"])},
        "has_uint32": int(saved["has_uint32"]),
        "uinteger": int(saved["uinteger"]),
    }
