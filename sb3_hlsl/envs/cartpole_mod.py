"""CartPole-mod, the cart-pole variant HLSL discovers skills on: the names of its three modules in one place.

- :mod:`sb3_hlsl.envs.cartpole_physics`: the constants, the dynamics (:func:`cartpole_update`,
  :func:`cartpole_step`), the limits (:func:`cartpole_terminated`) and the descriptor;
- :mod:`sb3_hlsl.envs.cartpole_env`: :class:`CartPoleModEnv`, the Gymnasium env (one copy, for
  users, SB3 and videos; registered as ``"CartPole-mod"``);
- :mod:`sb3_hlsl.envs.cartpole_batch`: :class:`BatchCartPoleMod`, B copies in one NumPy array (the
  samplers' ``BatchEnv``).

Both envs call the one dynamics function, so a batch copy and a single env follow bit-identical
trajectories. ``from sb3_hlsl.envs.cartpole_mod import ...`` gives every name of the three.
"""

from __future__ import annotations

from sb3_hlsl.envs.cartpole_batch import BatchCartPoleMod
from sb3_hlsl.envs.cartpole_env import CartPoleModEnv
from sb3_hlsl.envs.cartpole_physics import (
    FORCE_MAG,
    GRAVITY,
    LENGTH,
    MASSCART,
    MASSPOLE,
    NETWORK_OBS_INDICES,
    POLEMASS_LENGTH,
    RESET_BOUND,
    STATE_DIM,
    TAU,
    TOTAL_MASS,
    cartpole_descriptor,
    cartpole_step,
    cartpole_terminated,
    cartpole_update,
)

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
    "BatchCartPoleMod",
    "CartPoleModEnv",
    "cartpole_descriptor",
    "cartpole_step",
    "cartpole_terminated",
    "cartpole_update",
]
