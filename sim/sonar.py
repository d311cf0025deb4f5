"""The eight ultrasonic transducers' physics: cone of rays, nearest return, grazing loss, noise.

A ping casts `rays` rays evenly across the beam cone from the transducer's position (the robot's
own shape is masked out), keeps only hits whose angle of incidence to the surface normal is within
the grazing limit (a smooth wall beyond it reflects the sound away, Webots' 22.5 deg rule), takes
the nearest, adds Gaussian range noise (seeded), and returns the echo time 2 r / c, or None when
nothing returns within max range. A return closer than the minimum range reads as the minimum range
(the transducer's ring-down hides the true time, but something is there).

Optional crosstalk: a neighbouring transducer that fired within this one's listen window makes its
echo audible here too; the earlier of the two echoes is the reading (the classic short false echo).
The echo is returned at once: waiting for it is IPC-2's business (it owns the firing schedule).
"""

from __future__ import annotations

import math

import numpy as np
import pymunk

from omnilab.robot import Sonar
from sim.chipmunk import RayCaster
from sim.plant import ROBOT_CATEGORY, Plant
from sim.worldfile import SonarSim


class SonarModel:
    """Pings the plant's room; `ping(i, t)` -> echo time [s] or None."""

    def __init__(self, plant: Plant, sonar: Sonar, params: SonarSim):
        self.plant = plant
        self.sonar = sonar
        self.params = params
        self.rng = np.random.default_rng(params.seed)
        self.filter = pymunk.ShapeFilter(mask=pymunk.ShapeFilter.ALL_MASKS() ^ ROBOT_CATEGORY)
        self._rays = RayCaster(plant.space, self.filter)
        half = math.radians(sonar.beam_width_deg) / 2
        n = params.rays
        self.ray_offsets_rad = (
            [0.0] if n == 1 else [-half + 2 * half * k / (n - 1) for k in range(n)]
        )
        self.cos_grazing = math.cos(math.radians(sonar.grazing_limit_deg))
        self.n = len(sonar.transducer)
        self._last_fire_t = [-math.inf] * self.n
        self._last_echo_s: list[float | None] = [None] * self.n

    def true_range_m(self, index: int) -> float | None:
        """Noise-free range of the nearest return in the cone, or None."""
        tr = self.sonar.transducer[index]
        body = self.plant.body
        c, s = math.cos(body.angle), math.sin(body.angle)
        px, py = body.position
        ox = px + c * tr.x_m - s * tr.y_m
        oy = py + s * tr.x_m + c * tr.y_m
        axis = body.angle + tr.angle_rad
        max_r = self.sonar.max_range_m
        best: float | None = None
        first = self._rays.first
        for off in self.ray_offsets_rad:
            dx, dy = math.cos(axis + off), math.sin(axis + off)
            hit = first((ox, oy), (ox + dx * max_r, oy + dy * max_r))
            if hit is None:
                continue
            alpha, nx, ny = hit
            r = alpha * max_r
            if r <= 1e-9:
                r = 0.0  # the transducer touches (or is inside) the obstacle
            else:
                cos_inc = -(dx * nx + dy * ny)  # 1 when the ray meets the surface head on
                if cos_inc < self.cos_grazing:
                    continue  # grazing: the echo goes elsewhere
            if best is None or r < best:
                best = r
        return best

    def ping(self, index: int, t: float) -> float | None:
        """Fire transducer `index` at world time t [s]; the echo time [s] or None."""
        sonar = self.sonar
        r = self.true_range_m(index)
        echo: float | None = None
        if r is not None:
            r = r + float(self.rng.normal(0.0, sonar.noise_std_m)) if sonar.noise_std_m else r
            r = max(r, sonar.min_range_m)
            if r <= sonar.max_range_m:
                echo = 2.0 * r / sonar.speed_of_sound_m_s
        own = echo
        if self.params.crosstalk:
            window = sonar.listen_window_s
            for j in ((index - 1) % self.n, (index + 1) % self.n):
                if j == index or t - self._last_fire_t[j] >= window:
                    continue
                other = self._last_echo_s[j]
                if other is None:
                    continue
                heard = self._last_fire_t[j] + other - t  # its echo, on this one's time line
                if heard > 0.0 and (echo is None or heard < echo):
                    echo = heard
        self._last_fire_t[index] = t
        self._last_echo_s[index] = own  # what neighbours hear is this one's real echo
        return echo

    def echo_to_range_m(self, echo_s: float | None) -> float | None:
        return None if echo_s is None else echo_s * self.sonar.speed_of_sound_m_s / 2.0
