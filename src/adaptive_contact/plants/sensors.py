"""Sensor and actuator models, as wrappers around any plant. All random effects are seeded and
restart from the seed at ``reset``, so a run is reproducible from its scenario file.

``Sensed(plant, force=ForceSensor(...), encoder=Encoder(...), seed=0)`` corrupts what
``measure`` returns; ``Saturated(plant, tau_max)`` clips the torque the plant receives. The
wrapped plant's true force stays readable through ``true_force`` for metrics.
Sensor wrappers are for the sampled-data loop (one ``measure`` call per control period).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from ..controller import Measurement
from ..errors import ScenarioError


@dataclass(frozen=True)
class ForceSensor:
    """Force-magnitude sensor: f_meas = Q(f + bias + noise + spike), delayed, with dropouts.

    noise_std (N) white Gaussian; bias (N); resolution (N) quantisation step (0: none);
    delay_samples: the reading is that many control periods old; dropout_prob: probability of a
    NaN reading per sample; spike_prob / spike_magnitude (N): probability and size of a
    one-sample outlier of random sign; nan_bursts: ((t_start s, n_samples), ...) forced NaNs.
    """

    noise_std: float = 0.0
    bias: float = 0.0
    resolution: float = 0.0
    delay_samples: int = 0
    dropout_prob: float = 0.0
    spike_prob: float = 0.0
    spike_magnitude: float = 0.0
    nan_bursts: tuple = ()

    def __post_init__(self):
        for name in ("noise_std", "resolution", "spike_magnitude"):
            if getattr(self, name) < 0:
                raise ScenarioError(f"[sensors.force] {name} must be >= 0, got {getattr(self, name)}")
        for name in ("dropout_prob", "spike_prob"):
            if not 0 <= getattr(self, name) <= 1:
                raise ScenarioError(f"[sensors.force] {name} must be in [0, 1], got {getattr(self, name)}")
        if self.delay_samples < 0:
            raise ScenarioError(f"[sensors.force] delay_samples must be >= 0, got {self.delay_samples}")


@dataclass(frozen=True)
class Encoder:
    """Joint encoders: q quantised to ``resolution`` (rad or m; 0: none) and white noise of
    ``velocity_noise_std`` on qd."""

    resolution: float = 0.0
    velocity_noise_std: float = 0.0

    def __post_init__(self):
        if self.resolution < 0 or self.velocity_noise_std < 0:
            raise ScenarioError("[sensors.encoder] resolution and velocity_noise_std must be >= 0")


def _quantise(v, step):
    return np.round(v / step) * step if step > 0 else v


@dataclass(eq=False)
class Sensed:
    """A plant whose measurements pass through a force sensor and encoders."""

    plant: object
    force: ForceSensor = field(default_factory=ForceSensor)
    encoder: Encoder = field(default_factory=Encoder)
    seed: int = 0
    period: float = 1e-3  # control period (s): nan_bursts are counted in samples of it

    def __post_init__(self):
        self._begin()

    def _begin(self):
        self._rng = np.random.default_rng(self.seed)
        self._buffer: deque = deque(maxlen=self.force.delay_samples + 1)
        self._k = 0

    @property
    def n_joints(self):
        return self.plant.n_joints

    @property
    def robot(self):
        return self.plant.robot

    @property
    def contact(self):
        return self.plant.contact

    def reset(self, q0, qd0):
        self._begin()
        return self.plant.reset(q0, qd0)

    def joint_state(self, x):
        return self.plant.joint_state(x)

    def advance(self, x, u, t, dt):
        return self.plant.advance(x, u, t, dt)

    def true_force(self, x, t):
        return _true_force(self.plant, x, t)

    def measure(self, x, t):
        true = self.plant.measure(x, t)
        fs, rng = self.force, self._rng
        # Draw every random number every sample so that effects are independent of each other.
        noise, spike_u, spike_s, drop_u, vel_noise = (rng.standard_normal(), rng.random(),
                                                      rng.random(), rng.random(),
                                                      rng.standard_normal(true.qd.size))  # fmt: skip
        f = true.f + fs.bias + fs.noise_std * noise
        if spike_u < fs.spike_prob:
            f += fs.spike_magnitude * (1.0 if spike_s < 0.5 else -1.0)
        f = _quantise(f, fs.resolution)
        self._buffer.append(f)
        f = self._buffer[0]
        k = self._k
        if drop_u < fs.dropout_prob or any(round(t0 / self.period) <= k < round(t0 / self.period) + n
                                           for t0, n in fs.nan_bursts):  # fmt: skip
            f = float("nan")
        self._k += 1
        q = _quantise(true.q, self.encoder.resolution)
        qd = true.qd + self.encoder.velocity_noise_std * vel_noise
        return replace(true, q=q, qd=qd, f=float(f))


def _true_force(plant, x, t):
    if hasattr(plant, "true_force"):
        return plant.true_force(x, t)
    return plant.measure(x, t).f


@dataclass(frozen=True, eq=False)
class Saturated:
    """Actuators that deliver at most ``tau_max`` (scalar or (n,), N m or N) in magnitude."""

    plant: object
    tau_max: float | tuple

    @property
    def n_joints(self):
        return self.plant.n_joints

    @property
    def robot(self):
        return self.plant.robot

    @property
    def contact(self):
        return self.plant.contact

    def reset(self, q0, qd0):
        return self.plant.reset(q0, qd0)

    def joint_state(self, x):
        return self.plant.joint_state(x)

    def measure(self, x, t) -> Measurement:
        return self.plant.measure(x, t)

    def true_force(self, x, t):
        return _true_force(self.plant, x, t)

    def advance(self, x, u, t, dt):
        lim = np.broadcast_to(np.asarray(self.tau_max, dtype=float), np.shape(u))
        return self.plant.advance(x, np.clip(u, -lim, lim), t, dt)
