"""Clear errors for what HLSL cannot take: env spaces it does not support, files that are not HLSL models."""

from __future__ import annotations

import io
import pathlib
import zipfile
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

__all__ = ["check_env_spaces", "check_hlsl_zip", "check_spaces"]


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """One clear error for each kind of space HLSL cannot take, naming what it supports and the fix.

    Supported: a ``Discrete`` action space (categorical primitive skills) or a bounded 1-D ``Box``
    (Gaussian primitive skills), and a flat 1-D ``Box`` observation space (the encoders and
    decoders read vectors).
    """
    supported = ("HLSL supports a Discrete or a bounded 1-D Box action space and a flat (1-D) Box observation "
                 "space")
    if isinstance(action_space, spaces.MultiDiscrete | spaces.MultiBinary):
        raise ValueError(
            f"HLSL needs a Discrete or Box action space, got {type(action_space).__name__} {action_space}: "
            f"{supported}. Map the combinations of sub-actions to one Discrete index with an ActionWrapper."
        )
    if isinstance(action_space, spaces.Box):
        if len(action_space.shape) != 1:
            raise ValueError(
                f"HLSL needs a Discrete or Box action space with a flat (1-D) box, got shape {action_space.shape}: "
                f"{supported}. Flatten the actions with an ActionWrapper."
            )
        if not (np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all()):
            raise ValueError(
                f"HLSL needs a bounded action box, got {action_space} (infinite bounds): {supported}. The "
                "Gaussian skills' means live inside the box, so it must be finite: declare the bounds the env really "
                "has with gymnasium.wrappers.TransformAction(env, lambda a: a, Box(low, high)) (ClipAction keeps "
                "the infinite box it wraps, and RescaleAction refuses one)."
            )
        return _check_observations(observation_space, supported)
    if not isinstance(action_space, spaces.Discrete):
        raise ValueError(f"HLSL needs a Discrete or Box action space, got {action_space}: {supported}.")
    _check_observations(observation_space, supported)


def _check_observations(observation_space: spaces.Space, supported: str) -> None:
    if isinstance(observation_space, spaces.Dict | spaces.Tuple):
        raise ValueError(
            f"HLSL needs a flat Box observation space, got a {type(observation_space).__name__} space "
            f"{observation_space}: {supported}. Flatten it first (gymnasium.wrappers.FlattenObservation)."
        )
    if isinstance(observation_space, spaces.Box) and len(observation_space.shape) != 1:
        raise ValueError(
            f"HLSL needs a flat Box observation space, got shape {observation_space.shape} (an image or a "
            f"matrix): {supported}. Use the env's state observations, or a wrapper that turns the image into a "
            "feature vector (FlattenObservation flattens it, but pixels make poor skill features)."
        )
    if not isinstance(observation_space, spaces.Box):
        raise ValueError(
            f"HLSL needs a flat Box observation space, got {observation_space}: {supported}. "
            "Flatten it first (gymnasium.wrappers.FlattenObservation turns Discrete into one-hot)."
        )


def check_env_spaces(env: Any) -> None:
    if env is None or isinstance(env, str):
        if isinstance(env, str):
            try:
                spec = gym.spec(env)
            except gym.error.Error as exc:
                raise ValueError(f"unknown env id {env!r}: {exc}") from None
            del spec
        return
    if isinstance(env, gym.Env | VecEnv):
        check_spaces(env.observation_space, env.action_space)


def check_hlsl_zip(path: str | pathlib.Path | io.BufferedIOBase) -> None:
    """Clear errors for paths that are not HLSL models, before SB3 tries to unpickle them."""
    if isinstance(path, io.BufferedIOBase):
        return
    p = pathlib.Path(path)
    if not p.exists() and p.suffix == "" and p.with_suffix(".zip").exists():
        p = p.with_suffix(".zip")
    if not p.exists():
        raise FileNotFoundError(f"no HLSL model at {str(path)!r}")
    if not zipfile.is_zipfile(p):
        raise ValueError(f"{str(path)!r} is not a zip file; HLSL models are saved with model.save('name.zip')")
    with zipfile.ZipFile(p) as archive:
        names = set(archive.namelist())
        if "data" not in names:
            raise ValueError(f"{str(path)!r} is not a Stable-Baselines3 model zip (no 'data' entry)")
        if "trainer.pth" not in names or "policy.pth" not in names:
            raise ValueError(
                f"{str(path)!r} is a Stable-Baselines3 zip but not an HLSL model (it has {sorted(names)}); "
                "load it with the algorithm class that saved it"
            )
