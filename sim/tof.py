"""A VL6180X-like time-of-flight range sensor.

The VL6180X measures 0-100 mm (it reports millimetres), with a few millimetres of noise, at up to
about 90 Hz in continuous mode. It is cast as one ray against the scene: a leaf between the
sensor and the stem is what the sensor sees, as on the real robot ("the ToF sensor can become
occluded by a leaf, or may detect a knot").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .plant import LABEL_STEM
from .scene import Scene


@dataclass
class ToFConfig:
    rate_hz: float = 90.0  # new sample every 1/rate s of simulated time (the paper's loop rate)
    min_range_m: float = 0.0
    max_range_m: float = 0.100  # VL6180X nominal range
    sigma_m: float = 0.0008  # noise floor
    sigma_rel: float = 0.02  # plus noise proportional to range
    quantum_m: float = 0.001  # the sensor reports whole millimetres
    occluded: str = "reading"  # "reading": a leaf in the beam returns its distance; "none": None


class VL6180X:
    def __init__(self, config: ToFConfig | None = None, seed: int = 0):
        self.config = config or ToFConfig()
        if self.config.occluded not in ("reading", "none"):
            raise ValueError("ToFConfig.occluded must be 'reading' or 'none'")
        self.rng = np.random.default_rng(seed)
        self._next_t = 0.0
        self.value: float | None = None
        self.occluded = False  # the last sample's first hit was not the stem
        self.samples = 0

    def update(self, t: float, scene: Scene, origin: np.ndarray, direction: np.ndarray) -> bool:
        """Take a new sample when its period has elapsed; True when one was taken."""
        if t + 1e-12 < self._next_t:
            return False
        self._next_t = max(self._next_t + 1.0 / self.config.rate_hz, t)
        self.value = self.measure(scene, origin, direction)
        self.samples += 1
        return True

    def measure(self, scene: Scene, origin: np.ndarray, direction: np.ndarray) -> float | None:
        c = self.config
        d, label = scene.first_hit(origin, direction, c.max_range_m * 1.5)
        self.occluded = d is not None and label != LABEL_STEM
        if d is None:
            return None
        if self.occluded and c.occluded == "none":
            return None
        d = d + self.rng.normal(0.0, c.sigma_m + c.sigma_rel * d)
        if d < c.min_range_m or d > c.max_range_m:
            return None
        return float(np.round(max(d, 0.0) / c.quantum_m) * c.quantum_m)
