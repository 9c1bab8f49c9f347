"""Clear errors for what HLSL cannot take: env spaces it does not support, files that are not HLSL models."""

from __future__ import annotations

import io
import pathlib
import zipfile
from typing import Any

import gymnasium as gym
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

__all__ = ["check_env_spaces", "check_hlsl_zip", "check_spaces"]


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    if not isinstance(action_space, spaces.Discrete):
        raise ValueError(
            f"HLSL needs a Discrete action space (its primitive skills are categorical policies), got {action_space}. "
            "For continuous control, discretise the actions with a wrapper."
        )
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise ValueError(
            f"HLSL needs a flat Box observation space, got {observation_space}. "
            "Flatten it (e.g. gymnasium.wrappers.FlattenObservation) first."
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
