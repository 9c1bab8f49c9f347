"""What HLSL knows about an environment beyond its spaces, declared once per env.

HLSL itself needs only one fact an env's spaces do not give: which observation dimensions the
networks see (CartPole-mod hides the cart position, so skills cannot key on where the cart is).
The evaluation needs more: where the position lives (for travel metrics), where its velocity
lives (for the steadiness metrics: holding still, cruising at a speed), where the pole angle lives
and how far it may go (for the atlas and the hold-still band). An env declares them in a
:class:`EnvDescriptor` class attribute or property named ``hlsl_descriptor``; every other env
gets :meth:`EnvDescriptor.generic`, which claims nothing it cannot know (all dimensions seen, no
position, no angle), so no plot or metric ever mislabels a dimension of an unknown env.

Gymnasium's own envs cannot carry the attribute, so the ones HLSL has NumPy twins for get theirs
here (:data:`PENDULUM_DESCRIPTOR`, :data:`MOUNTAIN_CAR_CONTINUOUS_DESCRIPTOR`), looked up by the
exact unwrapped class: the Gymnasium env and its twin then report the same facts. Gymnasium's
MuJoCo locomotion envs get theirs from :func:`mujoco_descriptor`, by class name (importing their
classes would need MuJoCo installed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from gymnasium import spaces
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv
from gymnasium.envs.classic_control.pendulum import PendulumEnv

__all__ = [
    "MOUNTAIN_CAR_CONTINUOUS_DESCRIPTOR",
    "PENDULUM_DESCRIPTOR",
    "EnvDescriptor",
    "EnvFactory",
    "env_descriptor",
    "mujoco_descriptor",
]

#: a zero-argument callable that returns a new Gymnasium env instance
EnvFactory = Callable[[], gym.Env]


@dataclass(frozen=True)
class EnvDescriptor:
    """The facts HLSL and its evaluation use about an env.

    :param network_obs_indices: observation dimensions the networks see, in order.
    :param position_dim: observation (and state) dimension of a position whose change is the
        "travel" of a skill, or None when the env has none (no travel metrics then).
    :param angle_dim: observation dimension of a pole angle (drawn in the atlas), or None.
    :param angle_limit: the angle, in radians, at which the episode ends (normalises the atlas),
        or None when there is no limit.
    :param velocity_dim: observation dimension of the velocity of ``position_dim`` (the repertoire
        metrics' hold-still and cruise shares are measured on it), or None when the env declares
        none. Optional, so that every positional constructor call stays valid.
    :param coverage_dims: the observation dimensions of the body's position in the plane it moves
        on (MuJoCo's torso x, or x-y), on which METRA's state coverage counts 1 x 1 cells
        (:func:`~sb3_hlsl.evaluation.coverage.state_coverage`); None: ``(position_dim,)`` when
        there is a position, else no coverage.
    :param height_dim: observation dimension of the torso's height (MuJoCo's z), which the repertoire
        probe's locomotion features read (:func:`~sb3_hlsl.evaluation.repertoire_stats.locomotion_features`),
        or None.
    """

    network_obs_indices: tuple[int, ...]
    position_dim: int | None = None
    angle_dim: int | None = None
    angle_limit: float | None = None
    velocity_dim: int | None = None
    coverage_dims: tuple[int, ...] | None = None
    height_dim: int | None = None

    def __post_init__(self) -> None:
        indices = tuple(int(i) for i in self.network_obs_indices)
        if not indices or any(i < 0 for i in indices) or len(set(indices)) != len(indices):
            raise ValueError(
                "network_obs_indices must be distinct non-negative observation indices, "
                f"got {self.network_obs_indices!r}"
            )
        object.__setattr__(self, "network_obs_indices", indices)
        if self.coverage_dims is not None:
            dims = tuple(int(i) for i in self.coverage_dims)
            if not 1 <= len(dims) <= 2 or any(i < 0 for i in dims) or len(set(dims)) != len(dims):
                raise ValueError(
                    f"coverage_dims must be one or two distinct observation indices, got {self.coverage_dims!r}"
                )
            object.__setattr__(self, "coverage_dims", dims)
        for name in ("position_dim", "angle_dim", "velocity_dim", "height_dim"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 0):
                raise ValueError(f"{name} must be None or a non-negative observation index, got {value!r}")
        if self.angle_limit is not None and not self.angle_limit > 0:
            raise ValueError(f"angle_limit must be None or > 0 radians, got {self.angle_limit!r}")

    @classmethod
    def generic(cls, obs_dim: int) -> EnvDescriptor:
        """The safe default for an env that declares nothing: every dimension seen, nothing else claimed."""
        return cls(network_obs_indices=tuple(range(int(obs_dim))))

    @property
    def behaviour_dims(self) -> tuple[int, ...]:
        """The dimensions state coverage counts cells on: ``coverage_dims``, else ``(position_dim,)``, else ()."""
        if self.coverage_dims is not None:
            return self.coverage_dims
        return () if self.position_dim is None else (self.position_dim,)

    def check(self, obs_dim: int) -> EnvDescriptor:
        """Raise a clear error when an index does not exist in a ``obs_dim``-dimensional observation."""
        named = {"network_obs_indices": max(self.network_obs_indices), "position_dim": self.position_dim,
                 "angle_dim": self.angle_dim, "velocity_dim": self.velocity_dim,
                 "coverage_dims": max(self.coverage_dims) if self.coverage_dims else None,
                 "height_dim": self.height_dim}
        for name, index in named.items():
            if index is not None and index >= obs_dim:
                raise ValueError(
                    f"the env's hlsl_descriptor.{name} refers to observation dimension {index}, but observations "
                    f"have only {obs_dim} dimensions; fix the env's hlsl_descriptor"
                )
        return self


#: Pendulum-v1, observation ``[cos th, sin th, thdot]``: the networks see all three. No position: the
#: angle th lives only in the state (``atan2(sin, cos)`` is not an observation dimension, and
#: ``position_dim`` must index both the observation and the state), and it wraps around, so a
#: "travel" of th would not be a distance. No angle_dim either (the atlas reads an observation
#: dimension, and Pendulum has no angle limit), and no velocity_dim: thdot is not the velocity of a
#: declared position, and the cruise / hold-still metrics are defined for a travelling position.
PENDULUM_DESCRIPTOR = EnvDescriptor(network_obs_indices=(0, 1, 2))

#: MountainCarContinuous-v0, observation = state = ``[position, velocity]``: the networks see both
#: (the goal is a position, so hiding it would make the task unsolvable); the car's x is the position
#: whose change is a skill's travel, its velocity the velocity of that position. No pole angle.
MOUNTAIN_CAR_CONTINUOUS_DESCRIPTOR = EnvDescriptor(network_obs_indices=(0, 1), position_dim=0, velocity_dim=1)

#: descriptors of Gymnasium envs, by exact unwrapped class (a subclass may change the observation)
_GYMNASIUM_DESCRIPTORS: dict[type, EnvDescriptor] = {
    PendulumEnv: PENDULUM_DESCRIPTOR,
    Continuous_MountainCarEnv: MOUNTAIN_CAR_CONTINUOUS_DESCRIPTOR,
}


#: Gymnasium's MuJoCo locomotion envs by class name: (planar position dims, the torso height's qpos index)
_MUJOCO_LOCOMOTION: dict[str, tuple[int, int | None]] = {
    "HopperEnv": (1, 1), "Walker2dEnv": (1, 1), "HalfCheetahEnv": (1, 1), "AntEnv": (2, 2), "SwimmerEnv": (2, None),
}


def mujoco_descriptor(base: Any) -> EnvDescriptor | None:
    """The descriptor of a Gymnasium v5 MuJoCo locomotion env (unwrapped), or None for other envs.

    Made with ``exclude_current_positions_from_observation=False``, the observation starts with
    the torso's x (Ant and Swimmer: x, y), then the rest of ``qpos``, then ``qvel``. As with
    CartPole's x in the paper, the networks do not see the planar position (a skill should not key
    on where the body is), while the metrics read it: travel and coverage on x (x-y), steadiness on
    x's velocity ``qvel[0]``. Made the default way (position excluded) the env has no position to
    read, and the descriptor says only what the networks see: everything. The torso's height (its
    qpos z: Hopper, Walker2d, HalfCheetah ``qpos[1]``, Ant ``qpos[2]``; Swimmer has none) is what the
    repertoire probe reads beside x's travel and velocity.
    """
    known = _MUJOCO_LOCOMOTION.get(type(base).__name__)
    if known is None or not type(base).__module__.startswith("gymnasium.envs.mujoco"):
        return None
    n_planar, height = known
    obs_dim = int(base.observation_space.shape[0])
    if getattr(base, "_exclude_current_positions_from_observation", True):
        return EnvDescriptor.generic(obs_dim)
    nq = int(base.model.nq)
    return EnvDescriptor(
        network_obs_indices=tuple(range(n_planar, obs_dim)),
        position_dim=0,
        velocity_dim=nq,
        coverage_dims=tuple(range(n_planar)),
        height_dim=height,
    ).check(obs_dim)


def env_descriptor(env: Any) -> EnvDescriptor:
    """The :class:`EnvDescriptor` of ``env``: an env id, a Gymnasium env (wrapped or not) or a ``BatchEnv``.

    Looked up as ``hlsl_descriptor`` on the env, then on ``env.unwrapped`` (Gymnasium 1.x wrappers
    do not forward attributes), then among the Gymnasium envs with a known descriptor (the unwrapped
    class, when the wrappers keep its observation space); an env that declares none gets
    :meth:`EnvDescriptor.generic`.
    """
    if isinstance(env, str):
        probe = gym.make(env)
        try:
            return env_descriptor(probe)
        finally:
            probe.close()
    obs_space = env.observation_space
    if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
        raise TypeError(f"HLSL needs a 1-D Box observation space, got {obs_space!r}")
    obs_dim = int(obs_space.shape[0])
    for candidate in (env, getattr(env, "unwrapped", None)):
        declared = getattr(candidate, "hlsl_descriptor", None)
        if declared is None:
            continue
        if not isinstance(declared, EnvDescriptor):
            raise TypeError(
                f"{type(candidate).__name__}.hlsl_descriptor must be an sb3_hlsl.envs.EnvDescriptor, "
                f"got {type(declared).__name__}"
            )
        return declared.check(obs_dim)
    base = getattr(env, "unwrapped", None)
    known = _GYMNASIUM_DESCRIPTORS.get(type(base))
    if known is None and getattr(base, "observation_space", None) == obs_space:
        known = mujoco_descriptor(base)
    if known is not None and getattr(base, "observation_space", None) == obs_space:
        return known.check(obs_dim)
    return EnvDescriptor.generic(obs_dim)
