"""A hand-written CartPole-mod controller: the ceiling that downstream agents are measured against.

Discrete-time LQR on CartPole-mod's own dynamics, linearised about the upright pole, with the
linear force turned into CartPole-mod's two actions by its sign (bang-bang). The position error is
clipped, so a far goal does not ask for a lean the linearisation cannot carry. Nothing is learned:
the gains come from the Riccati equation of the physics in :func:`~sb3_hlsl.envs.cartpole_update`,
so the controller is as good as a simple engineer's would be, not tuned to a benchmark.

It has SB3's ``predict`` signature, so :func:`~sb3_hlsl.evaluation.downstream.evaluate_task` and
``evaluate_policy`` run it like any trained agent.
"""

from __future__ import annotations

import numpy as np

from sb3_hlsl.envs.cartpole_mod import cartpole_update

__all__ = ["LQRController", "cartpole_lqr", "cartpole_lqr_gain"]


def _linearise(step: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """(A (4, 4), B (4, 1)) of one CartPole-mod step about the upright rest state, by central differences."""

    def f(state: np.ndarray, force: float) -> np.ndarray:
        return np.array(cartpole_update(state[0], state[1], state[2], state[3], force), dtype=np.float64)

    zero = np.zeros(4)
    a = np.zeros((4, 4))
    for i in range(4):
        d = np.zeros(4)
        d[i] = step
        a[:, i] = (f(zero + d, 0.0) - f(zero - d, 0.0)) / (2.0 * step)
    b = ((f(zero, step) - f(zero, -step)) / (2.0 * step)).reshape(4, 1)
    return a, b


def cartpole_lqr(
    state_cost: tuple[float, float, float, float] = (1.0, 1.0, 10.0, 1.0),
    force_cost: float = 0.01,
    iterations: int = 5000,
) -> tuple[np.ndarray, np.ndarray]:
    """``(K (4,), P (4, 4))``: the LQR gain of ``u = -K (s - s*)`` and the cost-to-go ``e' P e``.

    From the discrete Riccati recursion. ``P`` is what the skill planner's hold task uses as a
    cost-to-go (:func:`sb3_hlsl.planning.hold_task`): the cost an optimal linear controller would
    still pay from the error ``e``.

    :param state_cost: diagonal of Q over (x, x_dot, theta, theta_dot): the pole angle weighs most.
    :param force_cost: R, the cost of force (N^-2).
    :param iterations: Riccati iterations (converged long before 5000 at tau = 0.02 s).
    """
    a, b = _linearise()
    q, r = np.diag(np.asarray(state_cost, dtype=np.float64)), np.array([[float(force_cost)]])
    p = q.copy()
    gain = np.zeros((1, 4))
    for _ in range(iterations):
        gain = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a - b @ gain)
    return gain.reshape(4), p


def cartpole_lqr_gain(
    state_cost: tuple[float, float, float, float] = (1.0, 1.0, 10.0, 1.0),
    force_cost: float = 0.01,
    iterations: int = 5000,
) -> np.ndarray:
    """The (4,) LQR gain K of the force ``u = -K (s - s*)`` (see :func:`cartpole_lqr`)."""
    return cartpole_lqr(state_cost, force_cost, iterations)[0]


class LQRController:
    """Balance the pole and bring the cart to ``target_x`` (then hold it there): push where LQR's force points.

    :param target_x: the cart position to go to and hold (metres).
    :param max_position_error: the position error the controller acts on is clipped to +-this
        (metres), which keeps the lean for a far goal within the linear regime.
    :param gain: the LQR gain (:func:`cartpole_lqr_gain` by default).
    """

    def __init__(self, target_x: float = 0.0, max_position_error: float = 3.0, gain: np.ndarray | None = None) -> None:
        if not np.isfinite(target_x) or not max_position_error > 0:
            raise ValueError(f"need a finite target_x and max_position_error > 0, got {target_x!r}, "
                             f"{max_position_error!r}")
        self.target_x = float(target_x)
        self.max_position_error = float(max_position_error)
        self.gain = cartpole_lqr_gain() if gain is None else np.asarray(gain, dtype=np.float64).reshape(4)

    def action(self, observation: np.ndarray) -> np.ndarray:
        """Actions (...,) int64 for observations (..., 4): 1 (push right) where the LQR force is positive."""
        error = np.asarray(observation, dtype=np.float64).copy()
        error[..., 0] = np.clip(error[..., 0] - self.target_x, -self.max_position_error, self.max_position_error)
        force = -(error @ self.gain)
        return (force > 0.0).astype(np.int64)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict``: a batch (n, 4) of observations gives (n,) actions; one (4,) gives one action."""
        del episode_start, deterministic  # a fixed, deterministic feedback law
        if isinstance(observation, dict):
            raise TypeError("LQRController takes CartPole-mod's Box observation, not a dict")
        return self.action(observation), state

    def __repr__(self) -> str:
        return f"LQRController(target_x={self.target_x}, max_position_error={self.max_position_error})"
