"""Top-down frames with highway-env's own pygame graphics, offscreen."""

from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import pygame
from highway_env.road.graphics import RoadGraphics, RoadObjectGraphics, WorldSurface
from highway_env.road.road import Road
from highway_env.vehicle.graphics import VehicleGraphics
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle

from arl_sim_bridge.world import World


class TopDownRenderer:
    """Draws a :class:`World` centred on the ego; the road is drawn once per map."""

    def __init__(self, size: tuple[int, int] = (600, 400), scaling: float = 4.0) -> None:
        self.size = size
        self.surface = WorldSurface(size, 0, pygame.Surface(size))
        self.surface.scaling = scaling
        self.surface.centering_position = [0.5, 0.5]
        self.road: Road | None = None

    def set_world(self, world: World) -> None:
        """Use the road network of ``world`` (a new episode may have a new map)."""
        self.road = Road(network=world.road.network, record_history=False)

    def render(self, world: World) -> np.ndarray:
        """Return an RGB array (H, W, 3) of the current state."""
        if self.road is None or self.road.network is not world.road.network:
            self.set_world(world)
        surface = self.surface
        surface.move_display_window_to(world.ego.position)
        RoadGraphics.display(self.road, surface)  # route and side lanes (ramps, junction arms)
        # Road-less vehicles: drawing needs no lane, and a lane search per vehicle is slow.
        for position, heading, speed in zip(*world.others(), strict=True):
            VehicleGraphics.display(Vehicle(None, position, heading, speed), surface,
                                    offscreen=True)
        obstacles = world.obstacles
        for center, heading, length, width in zip(obstacles.centers, obstacles.headings,
                                                  obstacles.lengths, obstacles.widths,
                                                  strict=True):
            obstacle = Obstacle(self.road, center, heading)
            obstacle.LENGTH, obstacle.WIDTH = float(length), float(width)
            RoadObjectGraphics.display(obstacle, surface, offscreen=True)
        ego = world.ego
        ego.color = VehicleGraphics.EGO_COLOR
        VehicleGraphics.display(ego, surface, offscreen=True)
        return np.moveaxis(pygame.surfarray.array3d(surface), 0, 1).copy()
