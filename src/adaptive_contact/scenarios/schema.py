"""Typed, validated scenario configuration (pydantic). One TOML file = one :class:`Scenario`.

Units are SI except fields named in degrees (``_deg``, ``rate_deg_s``) and rates in hertz
(``_hz``).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, model_validator

Vec = list[float]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PlanarRobot(Strict):
    """The paper's planar two-link arm (vertical plane, gravity along -y)."""

    type: Literal["planar_2link"]
    link_lengths: tuple[PositiveFloat, PositiveFloat] = (0.3, 0.2)
    masses: tuple[PositiveFloat, PositiveFloat] = (0.8, 0.6)
    com_distances: tuple[PositiveFloat, PositiveFloat] | None = None
    inertias: tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]] | None = None
    gravity: float = 9.81
    base: tuple[float, float] = (0.0, 0.0)


class CartesianRobot(Strict):
    """Prismatic axes along the base axes; constant M, J = I."""

    type: Literal["cartesian"]
    masses: Annotated[list[PositiveFloat], Field(min_length=2, max_length=3)] = [2.0, 1.5, 1.0]
    gravity: float = 9.81
    offset: Vec | None = None


class ShiftEvent(Strict):
    type: Literal["shift"]
    start: Annotated[float, Field(ge=0)]
    duration: PositiveFloat
    distance: float


class RotationEvent(Strict):
    type: Literal["rotation"]
    start: Annotated[float, Field(ge=0)]
    duration: PositiveFloat
    rate_deg_s: float
    pivot: Vec | None = None
    axis: Vec | None = None


class StiffnessEvent(Strict):
    type: Literal["stiffness"]
    time: Annotated[float, Field(ge=0)]
    stiffness: PositiveFloat


Event = Annotated[ShiftEvent | RotationEvent | StiffnessEvent, Field(discriminator="type")]


class Surface(Strict):
    """A flat surface: ``angle_deg`` (planar slope, n_s = [sin, -cos]) or ``normal`` (inward),
    and a ``point`` on it. ``events`` change the true surface during the run."""

    angle_deg: float | None = None
    normal: Vec | None = None
    point: Vec
    events: list[Event] = []

    @model_validator(mode="after")
    def _one_orientation(self):
        if (self.angle_deg is None) == (self.normal is None):
            raise ValueError("give exactly one of angle_deg (planar) or normal")
        return self


class Contact(Strict):
    """Force law f = stiffness * dx^exponent (N, m)."""

    stiffness: PositiveFloat
    exponent: PositiveFloat = 1.0


class Fingertip(Strict):
    radius: PositiveFloat


class InitialState(Strict):
    """Either ``joint_angles_deg`` / ``joints`` (SI), or a ``contact_point`` on the surface with
    an initial ``force`` (N), solved by inverse kinematics on the ``elbow`` branch."""

    joint_angles_deg: Vec | None = None
    joints: Vec | None = None
    contact_point: Vec | None = None
    force: PositiveFloat | None = None
    elbow: Literal["up", "down"] = "up"
    joint_velocities: Vec | None = None

    @model_validator(mode="after")
    def _one_pose(self):
        given = [self.joint_angles_deg is not None, self.joints is not None, self.contact_point is not None]
        if sum(given) != 1:
            raise ValueError("give exactly one of joint_angles_deg, joints or contact_point")
        if self.contact_point is not None and self.force is None:
            raise ValueError("contact_point needs the initial force (N) too")
        return self


class ConstantRef(Strict):
    type: Literal["constant"]
    value: float | Vec


class SinusoidRef(Strict):
    """offset + amplitude sin(omega t + phase_deg)."""

    type: Literal["sinusoid"]
    offset: float | Vec
    amplitude: float | Vec
    omega: float = 1.0
    phase_deg: float | Vec = 0.0


class MinJerkRef(Strict):
    type: Literal["min_jerk"]
    start: float | Vec
    end: float | Vec
    duration: PositiveFloat
    t0: Annotated[float, Field(ge=0)] = 0.0


class RampRef(Strict):
    """A straight line from ``start`` to ``end`` over [t0, t0 + duration] s, held outside."""

    type: Literal["ramp"]
    start: float | Vec
    end: float | Vec
    duration: PositiveFloat
    t0: Annotated[float, Field(ge=0)] = 0.0


class StepRef(Strict):
    """A step from ``start`` to ``end`` at ``time`` s, smoothed over ``rise_time`` s (a minimum-jerk
    transition, so f_d' and f_d'' stay finite)."""

    type: Literal["step"]
    start: float | Vec
    end: float | Vec
    time: Annotated[float, Field(ge=0)]
    rise_time: PositiveFloat = 0.01


class PiecewiseLinearRef(Strict):
    """Straight lines through (``times``, ``values``), held at the ends; ``times`` in s, strictly
    increasing."""

    type: Literal["piecewise_linear"]
    times: Annotated[list[float], Field(min_length=2)]
    values: Annotated[list[float | Vec], Field(min_length=2)]


class SumRef(Strict):
    """The sum of ``terms``, each a reference of any type (e.g. a step plus a sinusoid)."""

    type: Literal["sum"]
    terms: Annotated[list[Trajectory], Field(min_length=1)]


Trajectory = Annotated[
    ConstantRef | SinusoidRef | MinJerkRef | RampRef | StepRef | PiecewiseLinearRef | SumRef,
    Field(discriminator="type"),
]
SumRef.model_rebuild()


class References(Strict):
    force: Trajectory
    position: Trajectory


class Controller(Strict):
    """Gains of eqs (8), (22), (25)-(27); ``mu`` is the force-law exponent the controller
    assumes (default: the contact's)."""

    alpha: PositiveFloat
    beta: PositiveFloat
    gamma: Annotated[float, Field(ge=0)]
    k_f: Annotated[float, Field(ge=0)]
    D: list[PositiveFloat]
    Gamma: Annotated[list[PositiveFloat], Field(min_length=2, max_length=2)]
    Gamma_n: list[PositiveFloat]
    epsilon: PositiveFloat = 0.5
    mu: PositiveFloat | None = None


class Estimates(Strict):
    """Initial estimates: ``stiffness`` (k_s hat) or ``theta0``; ``theta1`` (m); the normal as
    ``normal_angle_deg`` (planar) or ``normal``; the force integral ``delta_F`` (N s)."""

    stiffness: PositiveFloat | None = None
    theta0: PositiveFloat | None = None
    theta1: float
    normal_angle_deg: float | None = None
    normal: Vec | None = None
    delta_F: float = 0.0

    @model_validator(mode="after")
    def _choices(self):
        if (self.stiffness is None) == (self.theta0 is None):
            raise ValueError("give exactly one of stiffness or theta0")
        if (self.normal_angle_deg is None) == (self.normal is None):
            raise ValueError("give exactly one of normal_angle_deg or normal")
        return self


class ForceSensorCfg(Strict):
    """Force-sensor model (N): white noise, bias, quantisation, delay (samples), NaN dropouts,
    spikes, and forced NaN bursts [[t_start_s, n_samples], ...]."""

    noise_std: Annotated[float, Field(ge=0)] = 0.0
    bias: float = 0.0
    resolution: Annotated[float, Field(ge=0)] = 0.0
    delay_samples: Annotated[int, Field(ge=0)] = 0
    dropout_prob: Annotated[float, Field(ge=0, le=1)] = 0.0
    spike_prob: Annotated[float, Field(ge=0, le=1)] = 0.0
    spike_magnitude: Annotated[float, Field(ge=0)] = 0.0
    nan_bursts: list[tuple[Annotated[float, Field(ge=0)], Annotated[int, Field(ge=1)]]] = []


class EncoderCfg(Strict):
    resolution: Annotated[float, Field(ge=0)] = 0.0
    velocity_noise_std: Annotated[float, Field(ge=0)] = 0.0


class Sensors(Strict):
    """Seeded sensor models (sampled-data mode only)."""

    seed: int = 0
    force: ForceSensorCfg = ForceSensorCfg()
    encoder: EncoderCfg = EncoderCfg()


class Actuators(Strict):
    """Torque limit of the real actuators (N m or N), scalar or one per joint."""

    tau_max: PositiveFloat | list[PositiveFloat]


class Safety(Strict):
    """The controller's defences (see adaptive_contact.controller.safety.SafetyConfig)."""

    force_filter_hz: PositiveFloat | None = None
    max_invalid: Annotated[int, Field(ge=1)] = 50
    recover_samples: Annotated[int, Field(ge=1)] = 10
    supervise_contact: bool = True
    contact_lost_force: Annotated[float, Field(ge=0)] = 0.5
    contact_lost_time: Annotated[float, Field(ge=0)] = 0.01
    contact_force: PositiveFloat = 1.0
    approach_speed: PositiveFloat = 0.002
    approach_gain: PositiveFloat = 100.0
    blend_time: PositiveFloat = 0.05
    tau_max: PositiveFloat | list[PositiveFloat] | None = None
    anti_windup: bool = True
    leakage: Annotated[float, Field(ge=0)] = 0.0
    stiffness_limit: PositiveFloat | None = None
    stiffness_limit_rate_hz: PositiveFloat = 1000.0
    stiffness_warn_fraction: Annotated[float, Field(gt=0, le=1)] = 0.8


class Simulation(Strict):
    """``continuous`` (solve_ivp) or ``sampled`` (controller at rate_hz, ZOH torque)."""

    mode: Literal["continuous", "sampled"] = "continuous"
    duration: PositiveFloat = 10.0
    rate_hz: PositiveFloat = 1000.0
    rtol: PositiveFloat = 1e-9
    atol: PositiveFloat = 1e-12
    method: Literal["DOP853", "RK45", "Radau", "LSODA", "BDF", "RK23"] = "DOP853"
    output_dt: PositiveFloat = 1e-3
    plant_substeps: Annotated[int, Field(ge=1)] = 1
    jitter: Annotated[float, Field(ge=0, lt=1)] = 0.0
    seed: int = 0


class Scenario(Strict):
    name: str = "unnamed"
    description: str = ""
    robot: Annotated[PlanarRobot | CartesianRobot, Field(discriminator="type")]
    surface: Surface
    contact: Contact
    fingertip: Fingertip
    initial: InitialState
    reference: References
    controller: Controller
    estimates: Estimates
    simulation: Simulation = Simulation()
    sensors: Sensors | None = None
    actuators: Actuators | None = None
    safety: Safety | None = None
