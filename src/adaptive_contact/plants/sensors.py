"""Sensor and actuator models, as wrappers around any plant. All random effects are seeded and
restart from the seed at ``reset``, so a run is reproducible from its scenario file.

``Sensed(plant, force=ForceSensor(...), encoder=Encoder(...), seed=0)`` corrupts what
``measure`` returns; ``Saturated(plant, tau_max)`` clips the torque the plant receives. Both
are :class:`~adaptive_contact.plants.base.PlantWrapper` objects: the wrapped plant's truth
stays readable through ``truth`` for V, W and the metrics.
Sensor wrappers are for the sampled-data loop (one ``measure`` call per control period).

Random numbers are counter-based: every draw is a hash (splitmix64) of (seed, sample index,
stream), turned into a uniform in (0, 1] or, by Box-Muller, a standard normal. A draw therefore
depends on nothing but its coordinates, so the readable wrapper here and the compiled loop of
:mod:`adaptive_contact.fast` draw the very same numbers, and so does the sampled loop's timing
jitter (:data:`JITTER_STREAM`). The corruption of one sample is written once, in
:func:`sensor_reading` (``register_jitable``), and shared by both paths.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numba.extending import overload, register_jitable

from ..cost import MAX_DELAY_SAMPLES
from ..errors import ScenarioError
from ..vmath import cos_turns, log_unit
from .base import PlantWrapper

MASK64 = 0xFFFFFFFFFFFFFFFF
_TWO_M53 = 1.0 / 9007199254740992.0  # 2^-53

# Streams of one sample's draws. A normal of stream j uses the uniform streams 2 j and 2 j + 1.
NORMAL_FORCE = 0  # force noise (uniform streams 0, 1)
UNIFORM_SPIKE, UNIFORM_SPIKE_SIGN, UNIFORM_DROPOUT = 2, 3, 4
NORMAL_VELOCITY = 3  # joint i's velocity noise is normal stream NORMAL_VELOCITY + i
JITTER_STREAM = 1 << 20  # the sampled loop's period jitter (uniform, seeded by SampledData.seed)

# Layout of the sensor parameter vector (see :func:`sensor_vector`).
(SP_NOISE, SP_BIAS, SP_RESOLUTION, SP_DELAY, SP_DROPOUT, SP_SPIKE_P, SP_SPIKE_MAG, SP_ENC_RES, SP_VEL_STD) = (
    range(9)
)
N_SP = 9


def to_u64(x):
    """x as an unsigned 64-bit integer (two's complement for negative x)."""
    return int(x) & MASK64


@overload(to_u64)
def _to_u64_compiled(x):
    return lambda x: np.uint64(x)


@register_jitable(inline="always")
def splitmix64(z):
    """One splitmix64 step (Steele, Lea & Flood 2014): a bijective 64-bit mixer."""
    z = (z + 0x9E3779B97F4A7C15) & MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return z ^ (z >> 31)


@register_jitable
def uniform_draw(seed, k, stream):
    """Uniform in (0, 1] at (seed, sample index k, stream), from 53 random bits (1.0 is the top
    value's rounding, once in 2^53)."""
    z = splitmix64(to_u64(seed))
    z = splitmix64(z ^ to_u64(k))
    z = splitmix64(z ^ to_u64(stream))
    return ((z >> 11) + 0.5) * _TWO_M53


@register_jitable
def normal_draw(seed, k, stream):
    """Standard normal at (seed, k, normal stream): Box-Muller on uniform streams 2 j, 2 j + 1,
    with the log and cosine of :mod:`adaptive_contact.vmath` (arithmetic only: the vectorised
    loop inlines this function and draws these numbers lane by lane in vector instructions, to
    the same bits)."""
    u1 = uniform_draw(seed, k, 2 * stream)
    u2 = uniform_draw(seed, k, 2 * stream + 1)
    return np.sqrt(-2.0 * log_unit(u1)) * cos_turns(u2)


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
        if not 0 <= self.delay_samples <= MAX_DELAY_SAMPLES:
            raise ScenarioError(
                f"[sensors.force] delay_samples must be in [0, {MAX_DELAY_SAMPLES}], got {self.delay_samples}"
            )


@dataclass(frozen=True)
class Encoder:
    """Joint encoders: q quantised to ``resolution`` (rad or m; 0: none) and white noise of
    ``velocity_noise_std`` on qd."""

    resolution: float = 0.0
    velocity_noise_std: float = 0.0

    def __post_init__(self):
        if self.resolution < 0 or self.velocity_noise_std < 0:
            raise ScenarioError("[sensors.encoder] resolution and velocity_noise_std must be >= 0")


def sensor_vector(force: ForceSensor, encoder: Encoder) -> np.ndarray:
    """The sensor parameters as the flat vector :func:`sensor_reading` takes (``SP_*`` layout)."""
    v = np.zeros(N_SP)
    v[[SP_NOISE, SP_BIAS, SP_RESOLUTION, SP_DELAY, SP_DROPOUT, SP_SPIKE_P, SP_SPIKE_MAG]] = (
        force.noise_std,
        force.bias,
        force.resolution,
        force.delay_samples,
        force.dropout_prob,
        force.spike_prob,
        force.spike_magnitude,
    )
    v[SP_ENC_RES], v[SP_VEL_STD] = encoder.resolution, encoder.velocity_noise_std
    return v


def burst_samples(force: ForceSensor, period: float) -> np.ndarray:
    """NaN bursts as (B, 2) [first sample, number of samples], counted in control periods."""
    rows = [(float(round(t0 / period)), float(n)) for t0, n in force.nan_bursts]
    return np.array(rows, dtype=float).reshape(-1, 2)


@register_jitable(inline="always")
def quantise(v, step):
    return np.round(v / step) * step if step > 0 else v


@register_jitable
def sensor_reading(f_true, q, qd, k, seed, sp, bursts, ring, q_out, qd_out):
    """Corrupt the k-th sample (k = 0, 1, ... from the start of the run) of the true force and
    joint state: returns the force reading and writes the encoder readings into q_out, qd_out.

    f_meas = Q(f + bias + noise + spike), ``delay`` samples old (the first reading until the
    line fills), NaN on a dropout or inside a burst; q quantised, qd plus white noise.
    sp: sensor vector (``SP_*``); bursts (B, 2) from :func:`burst_samples`; ring: the delay line,
    (delay + 1,) floats carried between samples. A draw is made only where its effect is
    enabled; with counter-based draws that changes no other draw.
    """
    f = f_true + sp[SP_BIAS]
    if sp[SP_NOISE] > 0.0:
        f += sp[SP_NOISE] * normal_draw(seed, k, NORMAL_FORCE)
    if sp[SP_SPIKE_P] > 0.0 and uniform_draw(seed, k, UNIFORM_SPIKE) < sp[SP_SPIKE_P]:
        sign = 1.0 if uniform_draw(seed, k, UNIFORM_SPIKE_SIGN) < 0.5 else -1.0
        f += sp[SP_SPIKE_MAG] * sign
    f = quantise(f, sp[SP_RESOLUTION])
    length = ring.shape[0]  # delay + 1
    ring[k % length] = f
    f = ring[max(0, k - (length - 1)) % length]
    dropped = sp[SP_DROPOUT] > 0.0 and uniform_draw(seed, k, UNIFORM_DROPOUT) < sp[SP_DROPOUT]
    for b in range(bursts.shape[0]):
        if bursts[b, 0] <= k < bursts[b, 0] + bursts[b, 1]:
            dropped = True
    if dropped:
        f = np.nan
    for i in range(q.shape[0]):
        q_out[i] = quantise(q[i], sp[SP_ENC_RES])
        qd_out[i] = qd[i]
        if sp[SP_VEL_STD] > 0.0:
            qd_out[i] += sp[SP_VEL_STD] * normal_draw(seed, k, NORMAL_VELOCITY + i)
    return f


@dataclass(eq=False)
class Sensed(PlantWrapper):
    """A plant whose measurements pass through a force sensor and encoders."""

    plant: object
    force: ForceSensor = field(default_factory=ForceSensor)
    encoder: Encoder = field(default_factory=Encoder)
    seed: int = 0
    period: float = 1e-3  # control period (s): nan_bursts are counted in samples of it

    def __post_init__(self):
        self._begin()

    def _begin(self):
        self._sp = sensor_vector(self.force, self.encoder)
        self._bursts = burst_samples(self.force, self.period)
        self._ring = np.zeros(self.force.delay_samples + 1)
        self._k = 0

    def reset(self, q0, qd0):
        self._begin()
        return self.plant.reset(q0, qd0)

    def measure(self, x, t):
        true = self.plant.measure(x, t)
        q, qd = np.empty(true.q.size), np.empty(true.qd.size)
        f = sensor_reading(
            float(true.f),
            np.asarray(true.q, float),
            np.asarray(true.qd, float),
            self._k,
            self.seed,
            self._sp,
            self._bursts,
            self._ring,
            q,
            qd,
        )
        self._k += 1
        return replace(true, q=q, qd=qd, f=float(f))


@dataclass(frozen=True, eq=False)
class Saturated(PlantWrapper):
    """Actuators that deliver at most ``tau_max`` (scalar or (n,), N m or N) in magnitude."""

    plant: object
    tau_max: float | tuple

    def advance(self, x, u, t, dt):
        lim = np.broadcast_to(np.asarray(self.tau_max, dtype=float), np.shape(u))
        return self.plant.advance(x, np.clip(u, -lim, lim), t, dt)
