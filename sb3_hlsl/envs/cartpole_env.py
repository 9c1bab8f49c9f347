"""CartPole-mod as a Gymnasium env: one copy, for users, SB3 and videos, with a camera that follows the cart.

The dynamics are :func:`~sb3_hlsl.envs.cartpole_physics.cartpole_update`, shared with the NumPy
batch :class:`~sb3_hlsl.envs.cartpole_batch.BatchCartPoleMod`, so both follow bit-identical
trajectories.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import logger, spaces
from gymnasium.error import DependencyNotInstalled

from sb3_hlsl.envs.cartpole_physics import (
    FORCE_MAG,
    LENGTH,
    RESET_BOUND,
    STATE_DIM,
    cartpole_descriptor,
    cartpole_observation_space,
    cartpole_update,
    check_thresholds,
)
from sb3_hlsl.envs.descriptor import EnvDescriptor

__all__ = ["CartPoleModEnv"]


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
        check_thresholds(theta_threshold_radians, x_threshold)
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
        self.observation_space = cartpole_observation_space(self.theta_threshold_radians, self.x_threshold)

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
