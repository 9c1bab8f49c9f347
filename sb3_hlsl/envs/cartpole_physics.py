"""CartPole-mod's physics: constants, the explicit-Euler update, the limits and the spaces.

The physics are the classic Barto/Sutton cart-pole (the same constants and explicit-Euler update as
Gymnasium's ``CartPoleEnv`` with ``kinematics_integrator="euler"``); only the episode ends differ:
the pole may lean to 45 degrees and the track is effectively unbounded (|x| <= 1000), so skills can
move the cart far in either direction. See docs/algorithm.md, section 0.

Both the Gymnasium env (:class:`~sb3_hlsl.envs.cartpole_env.CartPoleModEnv`) and the NumPy batch
(:class:`~sb3_hlsl.envs.cartpole_batch.BatchCartPoleMod`) call the one dynamics function
:func:`cartpole_update`, so a batch copy and a single env follow bit-identical trajectories.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_hlsl.envs.descriptor import EnvDescriptor

__all__ = [
    "FORCE_MAG",
    "GRAVITY",
    "LENGTH",
    "MASSCART",
    "MASSPOLE",
    "NETWORK_OBS_INDICES",
    "POLEMASS_LENGTH",
    "RESET_BOUND",
    "STATE_DIM",
    "TAU",
    "TOTAL_MASS",
    "cartpole_descriptor",
    "cartpole_observation_space",
    "cartpole_step",
    "cartpole_terminated",
    "cartpole_update",
    "check_thresholds",
]

# Classic cart-pole constants. The derived ones are computed exactly as Gymnasium computes them
# (``total_mass = masspole + masscart`` etc.) so that every float64 operation matches bit for bit.
GRAVITY = 9.8
MASSCART = 1.0
MASSPOLE = 0.1
TOTAL_MASS = MASSPOLE + MASSCART
LENGTH = 0.5  # half the pole's length
POLEMASS_LENGTH = MASSPOLE * LENGTH
FORCE_MAG = 10.0
TAU = 0.02  # seconds between state updates

#: the observation dimensions the HLSL networks see: everything but the cart position
#: (docs/algorithm.md, sections 0.1 and 2)
NETWORK_OBS_INDICES: tuple[int, ...] = (1, 2, 3)
#: state / observation size: (x, x_dot, theta, theta_dot)
STATE_DIM = 4
#: reset distribution: every component i.i.d. uniform in [-RESET_BOUND, RESET_BOUND]
RESET_BOUND = 0.05


def cartpole_descriptor(theta_threshold_radians: float) -> EnvDescriptor:
    """CartPole-mod's facts for HLSL: x (dim 0) is hidden from the networks and measures travel; x_dot is dim 1."""
    return EnvDescriptor(
        network_obs_indices=NETWORK_OBS_INDICES,
        position_dim=0,
        angle_dim=2,
        angle_limit=float(theta_threshold_radians),
        velocity_dim=1,
    )


def cartpole_update(
    x: Any, x_dot: Any, theta: Any, theta_dot: Any, force: Any
) -> tuple[Any, Any, Any, Any]:
    """The cart-pole physics: one explicit-Euler step of ``(x, x_dot, theta, theta_dot)`` under ``force``.

    Works element-wise on float64 scalars or arrays alike (NumPy ufuncs only), which is what lets the
    single env (scalars, like Gymnasium) and the batch (columns of a ``(B, 4)`` array) share it and
    stay bit-identical. The arithmetic follows Gymnasium's ``CartPoleEnv.step`` (euler branch)
    operation for operation, so it is also bit-identical to that env. Positions are updated with the
    OLD velocities. ``force`` is +10.0 (push right) or -10.0 (push left).
    """
    costheta = np.cos(theta)
    sintheta = np.sin(theta)
    temp = (force + POLEMASS_LENGTH * np.square(theta_dot) * sintheta) / TOTAL_MASS
    thetaacc = (GRAVITY * sintheta - costheta * temp) / (
        LENGTH * (4.0 / 3.0 - MASSPOLE * np.square(costheta) / TOTAL_MASS)
    )
    xacc = temp - POLEMASS_LENGTH * thetaacc * costheta / TOTAL_MASS
    return (
        x + TAU * x_dot,
        x_dot + TAU * xacc,
        theta + TAU * theta_dot,
        theta_dot + TAU * thetaacc,
    )


def cartpole_step(state: np.ndarray, action: np.ndarray | int, out: np.ndarray | None = None) -> np.ndarray:
    """One cart-pole step (:func:`cartpole_update`) for an array of copies.

    :param state: ``(..., 4)`` float64 array of ``(x, x_dot, theta, theta_dot)``.
    :param action: integer array broadcastable to ``state.shape[:-1]``; 1 pushes right (+10 N),
        0 pushes left (-10 N). It is NOT validated here (callers validate once per batch, so the
        hot path stays cheap); any value other than 0/1 gives a force of ``20*a - 10``.
    :param out: optional ``(..., 4)`` float64 array for the result (may be ``state`` itself).
    :returns: The new state, ``(..., 4)`` float64.
    """
    # 20*a - 10 is exactly +10.0 for a=1 and -10.0 for a=0.
    force = np.multiply(action, 2.0 * FORCE_MAG) - FORCE_MAG
    # All four components are computed before anything is written, so ``out`` may alias ``state``.
    new = cartpole_update(state[..., 0], state[..., 1], state[..., 2], state[..., 3], force)
    if out is None:
        out = np.empty(np.broadcast_shapes(state.shape, (*np.shape(force), STATE_DIM)), dtype=np.float64)
    for k in range(STATE_DIM):
        out[..., k] = new[k]
    return out


def cartpole_terminated(state: np.ndarray, theta_threshold_radians: float, x_threshold: float) -> np.ndarray:
    """Whether each copy of ``state (..., 4)`` is past a limit: ``|theta| > theta_thr`` or ``|x| > x_thr``.

    Strict inequalities, as in Gymnasium's CartPole (a state exactly on the limit is still alive).
    """
    return (np.abs(state[..., 0]) > x_threshold) | (np.abs(state[..., 2]) > theta_threshold_radians)


def cartpole_observation_space(theta_threshold_radians: float, x_threshold: float) -> spaces.Box:
    """Bounds like Gymnasium's CartPole: twice the limits, so a failing observation is still inside."""
    high = np.array([x_threshold * 2, np.inf, theta_threshold_radians * 2, np.inf], dtype=np.float32)
    return spaces.Box(-high, high, dtype=np.float32)


def check_thresholds(theta_threshold_radians: float, x_threshold: float) -> None:
    """Raise a ValueError unless both limits are finite positive numbers."""
    for name, value in (("theta_threshold_radians", theta_threshold_radians), ("x_threshold", x_threshold)):
        is_number = isinstance(value, (int, float, np.floating, np.integer))
        if not (is_number and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite positive number, got {value!r}")
