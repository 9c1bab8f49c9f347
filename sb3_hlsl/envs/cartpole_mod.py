"""CartPole-mod: the cart-pole variant HLSL discovers skills on, as a Gymnasium env and as a NumPy batch.

The physics are the classic Barto/Sutton cart-pole (the same constants and explicit-Euler update as
Gymnasium's ``CartPoleEnv`` with ``kinematics_integrator="euler"``); only the episode ends differ:
the pole may lean to 45 degrees and the track is effectively unbounded (|x| <= 1000), so skills can
move the cart far in either direction. See docs/algorithm.md, section 0.

Both :class:`CartPoleModEnv` (one copy, for users, SB3 and videos) and :class:`BatchCartPoleMod` (B
copies in one array, for the samplers, which take ~10^8 steps per training run) call the one dynamics
function :func:`cartpole_update`, so a batch copy and a single env follow bit-identical trajectories.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import logger, spaces
from gymnasium.error import DependencyNotInstalled

from sb3_hlsl.envs.descriptor import EnvDescriptor

__all__ = [
    "BatchCartPoleMod",
    "CartPoleModEnv",
    "cartpole_step",
    "cartpole_terminated",
    "cartpole_update",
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


def _observation_space(theta_threshold_radians: float, x_threshold: float) -> spaces.Box:
    """Bounds like Gymnasium's CartPole: twice the limits, so a failing observation is still inside."""
    high = np.array([x_threshold * 2, np.inf, theta_threshold_radians * 2, np.inf], dtype=np.float32)
    return spaces.Box(-high, high, dtype=np.float32)


def _check_thresholds(theta_threshold_radians: float, x_threshold: float) -> None:
    for name, value in (("theta_threshold_radians", theta_threshold_radians), ("x_threshold", x_threshold)):
        is_number = isinstance(value, (int, float, np.floating, np.integer))
        if not (is_number and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite positive number, got {value!r}")


class CartPoleModEnv(gym.Env[np.ndarray, np.int64]):
    """Cart-pole with a 45-degree angle limit and a +-1000 track: the HLSL training environment.

    Observation: ``float32`` ``(x, x_dot, theta, theta_dot)``; action: ``Discrete(2)`` (0 = push left,
    1 = push right); reward 1 per step including the terminal one (HLSL itself never uses it); reset
    draws all four state components uniformly from ``[-0.05, 0.05]``. Termination when
    ``|theta| > theta_threshold_radians`` or ``|x| > x_threshold``; the time limit comes from the
    ``TimeLimit`` wrapper added by ``gym.make`` (1000 steps for ``CartPole-mod``).

    :meth:`get_state` / :meth:`set_state` save and restore the float64 state exactly, which lets the
    samplers start a rollout where another one ended.

    Rendering (``"rgb_array"`` / ``"human"``, needs pygame) keeps the camera on the cart, because the
    cart drives far off any fixed 600-pixel view; tick marks and position labels on the track show the
    motion. ``world_width`` is the visible width of the track in metres (zoom), ``cart_scale`` and
    ``pole_scale`` scale the drawn cart and pole, which the wide-track evaluation variant uses.

    :param theta_threshold_radians: angle limit (pi/4 = 45 degrees).
    :param x_threshold: cart position limit.
    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``.
    :param world_width: metres of track shown across the frame.
    :param cart_scale: size factor of the drawn cart (1 = Gymnasium's 50x30 pixels).
    :param pole_scale: length factor of the drawn pole relative to its true length at this zoom.
    :param follow_cart: centre the view on the cart (True) or keep it on x = 0 like Gymnasium (False).
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}  # noqa: RUF012

    @property
    def hlsl_descriptor(self) -> EnvDescriptor:
        """The networks see (x_dot, theta, theta_dot); x is the travel, x_dot its velocity, theta the pole angle."""
        return cartpole_descriptor(self.theta_threshold_radians)

    #: frame size, as Gymnasium's CartPole
    screen_width: int = 600
    screen_height: int = 400
    #: colours used by the renderer (tests look for the cart colour)
    CART_COLOR: ClassVar[tuple[int, int, int]] = (0, 0, 0)
    POLE_COLOR: ClassVar[tuple[int, int, int]] = (202, 152, 101)
    AXLE_COLOR: ClassVar[tuple[int, int, int]] = (129, 132, 203)
    TRACK_COLOR: ClassVar[tuple[int, int, int]] = (90, 90, 90)
    TICK_COLOR: ClassVar[tuple[int, int, int]] = (130, 130, 130)
    LIMIT_COLOR: ClassVar[tuple[int, int, int]] = (200, 40, 40)

    def __init__(
        self,
        theta_threshold_radians: float = math.pi / 4,
        x_threshold: float = 1000.0,
        render_mode: str | None = None,
        world_width: float = 4.8,
        cart_scale: float = 1.0,
        pole_scale: float = 1.0,
        follow_cart: bool = True,
    ) -> None:
        _check_thresholds(theta_threshold_radians, x_threshold)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        if not (world_width > 0 and cart_scale > 0 and pole_scale > 0):
            raise ValueError(
                "world_width, cart_scale and pole_scale must be positive, got "
                f"{world_width!r}, {cart_scale!r}, {pole_scale!r}"
            )
        self.theta_threshold_radians = float(theta_threshold_radians)
        self.x_threshold = float(x_threshold)
        self.render_mode = render_mode
        self.world_width = float(world_width)
        self.cart_scale = float(cart_scale)
        self.pole_scale = float(pole_scale)
        self.follow_cart = bool(follow_cart)

        self.action_space = spaces.Discrete(2)
        self.observation_space = _observation_space(self.theta_threshold_radians, self.x_threshold)

        self.state: np.ndarray | None = None
        self.steps_beyond_terminated: int | None = None

        self.screen: Any = None
        self.clock: Any = None
        self.isopen = True
        self._font: Any = None

    # ------------------------------------------------------------------ dynamics
    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(
                f"invalid action {action!r} ({type(action).__name__}): CartPole-mod takes an integer "
                "0 (push left) or 1 (push right)"
            )
        if self.state is None:
            raise RuntimeError("Call reset() (or set_state()) before step().")
        # Scalar path (as fast as Gymnasium's CartPole); same arithmetic as the batch's array path.
        s = self.state
        force = FORCE_MAG if int(action) == 1 else -FORCE_MAG
        x, x_dot, theta, theta_dot = cartpole_update(s[0], s[1], s[2], s[3], force)
        self.state = np.array((x, x_dot, theta, theta_dot), dtype=np.float64)
        terminated = bool(abs(x) > self.x_threshold or abs(theta) > self.theta_threshold_radians)

        if not terminated:
            reward = 1.0
        elif self.steps_beyond_terminated is None:
            self.steps_beyond_terminated = 0
            reward = 1.0
        else:
            if self.steps_beyond_terminated == 0:
                logger.warn(
                    "You are calling 'step()' even though this environment has already returned "
                    "terminated = True. You should always call 'reset()' once you receive "
                    "'terminated = True' -- any further steps are undefined behavior."
                )
            self.steps_beyond_terminated += 1
            reward = 0.0

        if self.render_mode == "human":
            self.render()
        return self.state.astype(np.float32), reward, terminated, False, {}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = self.np_random.uniform(low=-RESET_BOUND, high=RESET_BOUND, size=(STATE_DIM,))
        self.steps_beyond_terminated = None
        if self.render_mode == "human":
            self.render()
        return self.state.astype(np.float32), {}

    def get_state(self) -> np.ndarray:
        """A float64 copy of ``(x, x_dot, theta, theta_dot)``; :meth:`set_state` restores it exactly."""
        if self.state is None:
            raise RuntimeError("Call reset() (or set_state()) before get_state().")
        return self.state.copy()

    def set_state(self, state: np.ndarray) -> np.ndarray:
        """Put the cart-pole in ``state`` (4 floats) and return its observation.

        Counts as the start of a new episode for the post-termination bookkeeping (the TimeLimit
        wrapper's step counter is not touched; reset the env first if that matters).
        """
        arr = np.asarray(state, dtype=np.float64)
        if arr.shape != (STATE_DIM,):
            raise ValueError(
                f"state must have shape ({STATE_DIM},) (x, x_dot, theta, theta_dot), got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"state must be finite, got {arr}")
        self.state = arr.copy()
        self.steps_beyond_terminated = None
        return self.state.astype(np.float32)

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            env_id = self.spec.id if self.spec is not None else "CartPole-mod"
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                "You can specify the render_mode at initialization, "
                f'e.g. gym.make("{env_id}", render_mode="rgb_array")'
            )
            return None
        try:
            import pygame
            from pygame import gfxdraw
        except ImportError as e:
            raise DependencyNotInstalled(
                'pygame is needed to render CartPole-mod; install it with `pip install "sb3-hlsl[extra]"` '
                "(or `pip install pygame`)"
            ) from e

        if self.screen is None:
            if self.render_mode == "human":
                pygame.display.init()
                self.screen = pygame.display.set_mode((self.screen_width, self.screen_height))
            else:  # rgb_array: an offscreen surface, no display needed
                self.screen = pygame.Surface((self.screen_width, self.screen_height))
        if self.clock is None:
            self.clock = pygame.time.Clock()
        if self.state is None:
            return None

        surf = self._draw(pygame, gfxdraw, self.state)
        self.screen.blit(surf, (0, 0))
        if self.render_mode == "human":
            pygame.event.pump()
            self.clock.tick(self.metadata["render_fps"])
            pygame.display.flip()
            return None
        return np.transpose(np.array(pygame.surfarray.pixels3d(self.screen)), axes=(1, 0, 2))

    @staticmethod
    def _tick_spacing(world_width: float) -> float:
        """A 1-2-5 spacing giving 6 to 15 ticks across the view."""
        raw = world_width / 12.0
        exp = math.floor(math.log10(raw))
        for mult in (1.0, 2.0, 5.0, 10.0):
            step = mult * 10.0**exp
            if step >= raw:
                return step
        return 10.0 ** (exp + 1)

    def _draw(self, pygame: Any, gfxdraw: Any, state: np.ndarray) -> Any:
        """Draw one frame in world-up coordinates (flipped at the end, as Gymnasium does)."""
        w, h = self.screen_width, self.screen_height
        scale = w / self.world_width  # pixels per metre
        x, theta = float(state[0]), float(state[2])
        camera_x = x if self.follow_cart else 0.0

        def to_px(world_x: float) -> float:
            return (world_x - camera_x) * scale + w / 2.0

        surf = pygame.Surface((w, h))
        surf.fill((255, 255, 255))

        cartwidth = 50.0 * self.cart_scale
        cartheight = 30.0 * self.cart_scale
        polewidth = max(10.0 * self.cart_scale, 2.0)
        polelen = scale * (2 * LENGTH) * self.pole_scale
        axleoffset = cartheight / 4.0
        carty = 100  # track height (bottom-up)

        # Track, tick marks every `spacing` metres (labelled), and the x limits when in view.
        gfxdraw.hline(surf, 0, w, carty, self.TRACK_COLOR)
        spacing = self._tick_spacing(self.world_width)
        left_world = camera_x - self.world_width / 2.0
        first = math.ceil(left_world / spacing)
        last = math.floor((camera_x + self.world_width / 2.0) / spacing)
        labels: list[tuple[int, str]] = []
        for k in range(first, last + 1):
            tick_x = k * spacing
            px = round(to_px(tick_x))
            major = k % 5 == 0
            gfxdraw.vline(surf, px, carty - (14 if major else 8), carty, self.TICK_COLOR)
            if major or last - first <= 15:
                labels.append((px, f"{tick_x:g}"))
        for limit in (-self.x_threshold, self.x_threshold):
            px = round(to_px(limit))
            if 0 <= px < w:
                gfxdraw.vline(surf, px, 0, h - 1, self.LIMIT_COLOR)

        cartx = to_px(x)
        if not -w <= cartx <= 2 * w:
            # Fixed camera and the cart far off-screen: nothing more to draw (and pygame's int16
            # pixel coordinates would overflow).
            return pygame.transform.flip(surf, False, True)

        # Cart.
        left, right, top, bottom = -cartwidth / 2, cartwidth / 2, cartheight / 2, -cartheight / 2
        corners = [(left, bottom), (left, top), (right, top), (right, bottom)]
        cart_coords = [(cx + cartx, cy + carty) for cx, cy in corners]
        gfxdraw.aapolygon(surf, cart_coords, self.CART_COLOR)
        gfxdraw.filled_polygon(surf, cart_coords, self.CART_COLOR)

        # Pole.
        left, right, top, bottom = -polewidth / 2, polewidth / 2, polelen - polewidth / 2, -polewidth / 2
        pole_coords = []
        for coord in [(left, bottom), (left, top), (right, top), (right, bottom)]:
            v = pygame.math.Vector2(coord).rotate_rad(-theta)
            pole_coords.append((v[0] + cartx, v[1] + carty + axleoffset))
        gfxdraw.aapolygon(surf, pole_coords, self.POLE_COLOR)
        gfxdraw.filled_polygon(surf, pole_coords, self.POLE_COLOR)
        radius = max(int(polewidth / 2), 1)
        gfxdraw.aacircle(surf, int(cartx), int(carty + axleoffset), radius, self.AXLE_COLOR)
        gfxdraw.filled_circle(surf, int(cartx), int(carty + axleoffset), radius, self.AXLE_COLOR)

        surf = pygame.transform.flip(surf, False, True)

        # Text goes on after the flip so it is upright: tick labels under the track, x in a corner.
        font = self._get_font(pygame)
        if font is not None:
            for px, text in labels:
                img = font.render(text, True, self.TICK_COLOR)
                surf.blit(img, (px - img.get_width() // 2, h - carty + 14))
            img = font.render(f"x = {x:.2f} m", True, (60, 60, 60))
            surf.blit(img, (8, 8))
        return surf

    def _get_font(self, pygame: Any) -> Any:
        """pygame's bundled default font, or None if pygame was built without font support."""
        if self._font is None:
            try:
                pygame.font.init()
                self._font = pygame.font.Font(None, 18)
            except Exception:  # pragma: no cover - depends on the pygame build
                self._font = False
        return self._font or None

    def close(self) -> None:
        if self.screen is not None:
            import pygame

            pygame.display.quit()
            pygame.quit()
            self.isopen = False
            self.screen = None
            self.clock = None
            self._font = None


class BatchCartPoleMod:
    """B copies of :class:`CartPoleModEnv` in one ``(B, 4)`` float64 array (implements ``BatchEnv``).

    The samplers step 400-6400 copies per call for hundreds of steps, so one vectorised NumPy update
    replaces B Python-level env steps (tens of millions of env-steps/s on one core, see
    ``benchmarks/bench_env.py``).

    Semantics (shared with :class:`~sb3_hlsl.envs.batch.GymBatchEnv`):

    - only copies in ``mask`` are stepped; the others keep their state and report ``terminated=False``;
    - a copy that ended (crossed a limit, or hit ``max_episode_steps``) is frozen: it is never stepped
      again until :meth:`reset` or :meth:`set_state`, and stepping it inside the mask reports
      ``terminated=True`` again with an unchanged observation;
    - ``max_episode_steps`` (None = no limit) mirrors the ``TimeLimit`` wrapper: a copy ends when it
      has taken that many steps since its last reset/set_state (truncation counts as an end);
    - resets draw from one ``np.random.Generator``; with ``num_envs=1`` and the same seed the reset
      states equal those of ``CartPoleModEnv.reset(seed=...)``.

    :param num_envs: number of copies B.
    :param theta_threshold_radians: angle limit, as in :class:`CartPoleModEnv`.
    :param x_threshold: position limit, as in :class:`CartPoleModEnv`.
    :param seed: seed of the reset generator.
    :param max_episode_steps: optional per-copy step limit (see above).
    """

    @property
    def hlsl_descriptor(self) -> EnvDescriptor:
        """The same facts as :attr:`CartPoleModEnv.hlsl_descriptor`."""
        return cartpole_descriptor(self.theta_threshold_radians)

    def __init__(
        self,
        num_envs: int,
        theta_threshold_radians: float = math.pi / 4,
        x_threshold: float = 1000.0,
        seed: int | None = None,
        max_episode_steps: int | None = None,
    ) -> None:
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        _check_thresholds(theta_threshold_radians, x_threshold)
        if max_episode_steps is not None and (
            not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be None or a positive integer, got {max_episode_steps!r}"
            )
        self.num_envs = int(num_envs)
        self.theta_threshold_radians = float(theta_threshold_radians)
        self.x_threshold = float(x_threshold)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.action_space = spaces.Discrete(2)
        self.observation_space = _observation_space(self.theta_threshold_radians, self.x_threshold)

        b = self.num_envs
        self._state = np.zeros((b, STATE_DIM), dtype=np.float64)
        self._next = np.empty((b, STATE_DIM), dtype=np.float64)
        self._ended = np.zeros(b, dtype=bool)
        self._valid = np.zeros(b, dtype=bool)  # copies that have been reset or written
        self._all_valid = False
        self._any_ended = False
        self._steps = np.zeros(b, dtype=np.int64)
        self._no_term = np.zeros(b, dtype=bool)
        self._rng = np.random.default_rng(seed)

    @classmethod
    def from_env(
        cls,
        env: gym.Env,
        num_envs: int,
        seed: int | None = None,
        max_episode_steps: int | None = None,
    ) -> BatchCartPoleMod:
        """A batch with the thresholds of ``env`` (a :class:`CartPoleModEnv`, possibly wrapped)."""
        base = env.unwrapped
        if not isinstance(base, CartPoleModEnv):
            raise TypeError(f"from_env needs a CartPoleModEnv (possibly wrapped), got {type(base).__name__}")
        return cls(
            num_envs,
            theta_threshold_radians=base.theta_threshold_radians,
            x_threshold=base.x_threshold,
            seed=seed,
            max_episode_steps=max_episode_steps,
        )

    def __repr__(self) -> str:
        return (
            f"BatchCartPoleMod(num_envs={self.num_envs}, theta_threshold_radians="
            f"{self.theta_threshold_radians:.6g}, x_threshold={self.x_threshold:g}, "
            f"max_episode_steps={self.max_episode_steps})"
        )

    # ------------------------------------------------------------------ validation
    def _check_mask(self, mask: np.ndarray | None) -> np.ndarray | None:
        if mask is None:
            return None
        m = np.asarray(mask)
        if m.dtype != np.bool_:
            raise ValueError(f"mask must be a bool array of shape ({self.num_envs},), got dtype {m.dtype}")
        if m.shape != (self.num_envs,):
            raise ValueError(f"mask must have shape ({self.num_envs},) (one flag per copy), got {m.shape}")
        return m

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (self.num_envs,):
            raise ValueError(
                f"actions must have shape ({self.num_envs},) (one action per copy), got shape {a.shape}"
            )
        if a.dtype.kind not in "iub":
            raise ValueError(f"actions must be integers in {{0, 1}}, got dtype {a.dtype}")
        if a.dtype.kind != "b" and a.size and (a.min() < 0 or a.max() > 1):
            bad = a[(a < 0) | (a > 1)]
            raise ValueError(
                "actions must be in {0, 1} (0 = push left, 1 = push right), "
                f"got values {np.unique(bad)[:10]}"
            )
        return a

    def _check_states(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states)
        if s.shape != (self.num_envs, STATE_DIM):
            raise ValueError(
                f"states must have shape ({self.num_envs}, {STATE_DIM}) "
                f"(x, x_dot, theta, theta_dot per copy), got shape {s.shape}"
            )
        if s.dtype.kind not in "fiu":
            raise ValueError(f"states must be a float array, got dtype {s.dtype}")
        return s.astype(np.float64, copy=False)

    def _require_valid(self, mask: np.ndarray | None, what: str) -> None:
        if self._all_valid:
            return
        bad = ~self._valid if mask is None else mask & ~self._valid
        if bad.any():
            raise RuntimeError(
                f"{what}: copies {np.flatnonzero(bad)[:10].tolist()} have not been reset; call reset() or "
                "set_state() first"
            )

    # ------------------------------------------------------------------ BatchEnv interface
    def seed(self, seed: int | None) -> None:
        """Re-seed the reset generator (``np.random.default_rng(seed)``)."""
        self._rng = np.random.default_rng(seed)

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Draw fresh start states for the copies in ``mask`` (all if None); return all observations."""
        m = self._check_mask(mask)
        if m is None:
            self._state[:] = self._rng.uniform(-RESET_BOUND, RESET_BOUND, size=(self.num_envs, STATE_DIM))
            self._mark_started(None)
        else:
            k = int(np.count_nonzero(m))
            if k:
                self._state[m] = self._rng.uniform(-RESET_BOUND, RESET_BOUND, size=(k, STATE_DIM))
                self._mark_started(m)
        return self.observe()

    def _mark_started(self, m: np.ndarray | None) -> None:
        if m is None:
            self._ended[:] = False
            self._valid[:] = True
            self._steps[:] = 0
        else:
            self._ended[m] = False
            self._valid[m] = True
            self._steps[m] = 0
        self._any_ended = bool(self._ended.any())
        self._all_valid = bool(self._valid.all())

    def step(self, actions: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Step the copies in ``mask`` (all if None) that have not ended; see the class docstring."""
        a = self._check_actions(actions)
        m = self._check_mask(mask)
        self._require_valid(m, "step")
        state = self._state
        if m is None and not self._any_ended:
            # Hot path: every copy steps; write in place.
            cartpole_step(state, a, out=state)
            terminated = cartpole_terminated(state, self.theta_threshold_radians, self.x_threshold)
            if self.max_episode_steps is not None:
                self._steps += 1
                terminated |= self._steps >= self.max_episode_steps
            self._ended = terminated.copy()
            self._any_ended = bool(terminated.any())
            return state.astype(np.float32), terminated

        # Masked path: compute every copy (vectorised), keep only the active ones.
        active = ~self._ended if m is None else m & ~self._ended
        nxt = cartpole_step(state, a, out=self._next)
        np.copyto(state, nxt, where=active[:, None])
        ended_now = active & cartpole_terminated(state, self.theta_threshold_radians, self.x_threshold)
        if self.max_episode_steps is not None:
            self._steps += active
            ended_now |= active & (self._steps >= self.max_episode_steps)
        self._ended |= ended_now
        self._any_ended = bool(self._ended.any())
        terminated = self._ended.copy() if m is None else self._ended & m
        return state.astype(np.float32), terminated

    def get_state(self) -> np.ndarray:
        """``(B, 4)`` float64 copy of every copy's ``(x, x_dot, theta, theta_dot)``."""
        self._require_valid(None, "get_state")
        return self._state.copy()

    def set_state(self, states: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Write ``states`` into the copies in ``mask`` (a new episode for them); return all observations."""
        s = self._check_states(states)
        m = self._check_mask(mask)
        rows = s if m is None else s[m]
        if not np.all(np.isfinite(rows)):
            raise ValueError("states must be finite (rows selected by mask)")
        if m is None:
            self._state[:] = s
        else:
            self._state[m] = rows
        self._mark_started(m)
        return self.observe()

    def observe(self) -> np.ndarray:
        """``(B, 4)`` float32 observations; copies never reset read as zeros."""
        return self._state.astype(np.float32)

    def close(self) -> None:
        """Nothing to release (one NumPy array); part of the ``BatchEnv`` interface."""

    @property
    def ended(self) -> np.ndarray:
        """Copy of the per-copy 'ended and frozen' flags."""
        return self._ended.copy()
