"""Top-down view of a hallway with pygame: an ``rgb_array`` picture or a ``human`` window.

Works headless: ``rgb_array`` draws on an off-screen surface, and ``human`` opens a window that
``SDL_VIDEODRIVER=dummy`` turns into an invisible one.
"""

from __future__ import annotations

import math
import os

import numpy as np

from gcg_envs.layout import OUTER_HALF, Layout

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame

__all__ = ["TopDownRenderer"]

BACKGROUND = (45, 45, 52)
FLOOR = (225, 225, 215)
WALL = (20, 20, 20)
OBSTACLE = (70, 110, 170)
CAR = (200, 40, 40)
RAY = (240, 190, 40)


class TopDownRenderer:
    """Draws layout, car and rays seen from above, x to the right and y up.

    :param render_mode: ``"rgb_array"`` or ``"human"``.
    :param size: picture side [px].
    :param fps: frame rate of the ``human`` window [Hz].
    """

    def __init__(self, render_mode: str, size: int = 600, fps: float = 4.0) -> None:
        self.render_mode, self.size, self.fps = render_mode, size, fps
        self.scale = size / (2 * (OUTER_HALF + 2.0))  # [px/m]
        self.surface = pygame.Surface((size, size))
        self.window: pygame.Surface | None = None
        self.clock: pygame.time.Clock | None = None

    def _px(self, x: float, y: float) -> tuple[float, float]:
        return (self.size / 2 + x * self.scale, self.size / 2 - y * self.scale)

    def draw(
        self,
        layout: Layout,
        pose: tuple[float, float, float],
        length: float,
        width: float,
        rays: np.ndarray | None = None,
    ) -> np.ndarray | None:
        """Draw one frame; return (size, size, 3) uint8 in ``rgb_array`` mode, else None.

        :param pose: car centre x, y [m] and heading [rad].
        :param length: car length [m]; ``width`` its width [m].
        :param rays: optional camera rays as segments (W, 4): x0, y0, x1, y1 [m].
        """
        s = self.surface
        s.fill(BACKGROUND)
        outer = layout.walls[:4, :2]
        inner = layout.walls[4:8, :2]
        pygame.draw.polygon(s, FLOOR, [self._px(*p) for p in outer])
        pygame.draw.polygon(s, BACKGROUND, [self._px(*p) for p in inner])
        for x0, y0, x1, y1 in layout.walls:
            pygame.draw.line(s, WALL, self._px(x0, y0), self._px(x1, y1), 3)
        for corners in layout.box_corners:
            pygame.draw.polygon(s, OBSTACLE, [self._px(*c) for c in corners])
        for x, y, r in layout.circles:
            pygame.draw.circle(s, OBSTACLE, self._px(x, y), max(1.0, r * self.scale))
        x, y, heading = pose
        if rays is not None:
            for x0, y0, x1, y1 in rays:
                pygame.draw.line(s, RAY, self._px(x0, y0), self._px(x1, y1), 1)
        c, si = math.cos(heading), math.sin(heading)
        corners = [
            (x + c * dx - si * dy, y + si * dx + c * dy)
            for dx, dy in (
                (-length / 2, -width / 2),
                (length / 2, -width / 2),
                (length / 2, width / 2),
                (-length / 2, width / 2),
            )
        ]
        pygame.draw.polygon(s, CAR, [self._px(*p) for p in corners])
        nose = (x + c * length / 2, y + si * length / 2)
        pygame.draw.line(s, WALL, self._px(x, y), self._px(*nose), 2)
        if self.render_mode == "rgb_array":
            return np.transpose(pygame.surfarray.array3d(s), (1, 0, 2)).copy()
        self._show()
        return None

    def _show(self) -> None:
        if self.window is None:
            pygame.display.init()
            pygame.display.set_caption("gcg-nav hallway")
            self.window = pygame.display.set_mode((self.size, self.size))
            self.clock = pygame.time.Clock()
        self.window.blit(self.surface, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        assert self.clock is not None
        self.clock.tick(self.fps)

    def close(self) -> None:
        """Close the window, if one is open."""
        if self.window is not None:
            pygame.display.quit()
            self.window = None
