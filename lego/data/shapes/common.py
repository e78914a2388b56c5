"""What every shape generator draws with: a palette of related colours and uniform draws."""

from __future__ import annotations

import colorsys

import numpy as np


class Palette:
    """A few related colours per object: main, second (same hue family) and accent."""

    def __init__(self, rng: np.random.Generator):
        h = rng.uniform(0, 1)
        s = rng.uniform(0.15, 0.85)
        v = rng.uniform(0.45, 0.95)
        self.main = np.array(colorsys.hsv_to_rgb(h, s, v))
        self.second = np.array(colorsys.hsv_to_rgb((h + rng.uniform(-0.08, 0.08)) % 1,
                                                   s * rng.uniform(0.4, 1.0), v * rng.uniform(0.55, 0.9)))
        self.accent = np.array(colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.0, 0.6),
                                                   rng.uniform(0.15, 0.9)))


def U(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def chance(rng, p):
    return bool(rng.uniform() < p)


def draw_size(rng, ranges) -> tuple[float, ...]:
    """One uniform draw per (lo, hi) range, in order: e.g. the (height, width, depth) of a box."""
    return tuple(U(rng, lo, hi) for lo, hi in ranges)
