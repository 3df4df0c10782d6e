"""Typed, validated scenario configuration (pydantic). One TOML file = one :class:`Scenario`.

Units are SI except fields named in degrees (``_deg``, ``rate_deg_s``) and rates in hertz
(``_hz``).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic import Strict as _StrictType

from ..cost import MAX_DELAY_SAMPLES, MAX_DURATION_S, MAX_RATE_HZ, MAX_SUBSTEPS, MIN_OUTPUT_DT_S, MIN_RATE_HZ

# Every number is a finite TOML number (never a string, a boolean, nan or inf) within a
# physical range: the bounds below are part of the file format (docs/scenarios.md lists them).
Real = Annotated[float, _StrictType(), Field(allow_inf_nan=False)]
Count = Annotated[int, _StrictType()]


def real(lo=None, hi=None, *, gt=None, lt=None):
    """A finite number in [lo, hi] (or (gt, ...), (..., lt))."""
    return Annotated[Real, Field(ge=lo, le=hi, gt=gt, lt=lt)]


Length = real(-1e3, 1e3)  # m: positions, offsets, distances
PosLength = real(1e-6, 1e3)
Time = real(0, 1e6)  # s: instants in a run
Span = real(1e-6, 1e6)  # s: durations within a run
Force = real(-1e6, 1e6)  # N
Degrees = real(-1e4, 1e4)
Gain = real(gt=0, hi=1e12)
Rate = real(-1e5, 1e5)  # rad/s, deg/s
Vec = list[Length]

Mass = real(1e-6, 1e6)  # kg
Gravity = real(-1e3, 1e3)  # m/s^2
Stiffness = real(1e-6, 1e12)  # N/m (N/m^mu for the Hertz law)
Exponent = real(0.1, 10)
Torque = real(gt=0, hi=1e9)  # N m or N
Value = real(-1e6, 1e6) | list[real(-1e6, 1e6)]  # a reference's value: N, or m per axis


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PlanarRobot(Strict):
    """The paper's planar two-link arm (vertical plane, gravity along -y)."""

    type: Literal["planar_2link"]
    link_lengths: tuple[PosLength, PosLength] = (0.3, 0.2)
    masses: tuple[Mass, Mass] = (0.8, 0.6)
    com_distances: tuple[PosLength, PosLength] | None = None
    inertias: tuple[real(0, 1e6), real(0, 1e6)] | None = None
    gravity: Gravity = 9.81
    base: tuple[Length, Length] = (0.0, 0.0)


class CartesianRobot(Strict):
    """Prismatic axes along the base axes; constant M, J = I."""

    type: Literal["cartesian"]
    masses: Annotated[list[Mass], Field(min_length=2, max_length=3)] = [2.0, 1.5, 1.0]
    gravity: Gravity = 9.81
    offset: Vec | None = None


class UrdfRobot(Strict):
    """Any serial arm from a URDF, through Pinocchio: ``urdf`` is a bundled model (planar_2link,
    arm3, and with the robots extra ur5 and panda) or a path to a .urdf file (relative to the
    scenario file). The rigid tip is ``tip_offset`` (m) in ``tip_frame``'s coordinates (the
    fingertip centre). ``joints`` are the joints the controller drives (default: all); the
    others are held at ``locked`` (rad or m, default 0). ``gravity`` (m/s^2) in world axes; the
    base at ``base_xyz`` (m) turned by ``base_rpy_deg``; ``plane``: the world axes of the task
    position (``xy`` for an arm that moves in the x-y plane). ``posture``: driven joints whose
    own coordinates join the task, held at their initial values, so that an arm with more
    driven joints than task axes (a UR5 or a Panda for a 3-D position) serves a square task;
    without it such an arm is redundant and the controller resolves it by its weighted
    pseudo-inverse. ``orientation_rpy_deg``: the tip frame's held orientation (world
    roll-pitch-yaw, deg), which makes the task a pose task (m = 6)."""

    type: Literal["urdf"]
    urdf: Annotated[str, Field(min_length=1)]
    tip_frame: Annotated[str, Field(min_length=1)]
    tip_offset: tuple[Length, Length, Length] = (0.0, 0.0, 0.0)
    joints: Annotated[list[str], Field(min_length=1)] | None = None
    locked: dict[str, real(-1e3, 1e3)] = {}
    gravity: tuple[Gravity, Gravity, Gravity] = (0.0, 0.0, -9.81)
    base_xyz: tuple[Length, Length, Length] = (0.0, 0.0, 0.0)
    base_rpy_deg: tuple[Degrees, Degrees, Degrees] = (0.0, 0.0, 0.0)
    plane: Literal["xyz", "xy", "xz", "yz"] = "xyz"
    posture: list[str] = []
    orientation_rpy_deg: tuple[Degrees, Degrees, Degrees] | None = None


class ShiftEvent(Strict):
    type: Literal["shift"]
    start: Time
    duration: Span
    distance: Length


class RotationEvent(Strict):
    type: Literal["rotation"]
    start: Time
    duration: Span
    rate_deg_s: Rate
    pivot: Vec | None = None
    axis: Vec | None = None


class StiffnessEvent(Strict):
    type: Literal["stiffness"]
    time: Time
    stiffness: Stiffness


Event = Annotated[ShiftEvent | RotationEvent | StiffnessEvent, Field(discriminator="type")]


class Surface(Strict):
    """A flat surface: ``angle_deg`` (planar slope, n_s = [sin, -cos]) or ``normal`` (inward),
    and a ``point`` on it. ``events`` change the true surface during the run."""

    angle_deg: Degrees | None = None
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

    stiffness: Stiffness
    exponent: Exponent = 1.0


class Fingertip(Strict):
    radius: real(1e-6, 1.0)


class InitialState(Strict):
    """Either ``joint_angles_deg`` / ``joints`` (SI), or a ``contact_point`` on the surface with
    an initial ``force`` (N), solved by inverse kinematics on the ``elbow`` branch (planar arm)
    or, for URDF arms, from ``ik_seed_deg`` (default: mid-range of the joint limits)."""

    joint_angles_deg: list[Degrees] | None = None
    joints: Vec | None = None
    contact_point: Vec | None = None
    force: real(gt=0, hi=1e6) | None = None
    elbow: Literal["up", "down"] = "up"
    ik_seed_deg: list[Degrees] | None = None
    joint_velocities: list[Rate] | None = None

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
    value: Value


class SinusoidRef(Strict):
    """offset + amplitude sin(omega t + phase_deg)."""

    type: Literal["sinusoid"]
    offset: Value
    amplitude: Value
    omega: Rate = 1.0
    phase_deg: Degrees | list[Degrees] = 0.0


class MinJerkRef(Strict):
    type: Literal["min_jerk"]
    start: Value
    end: Value
    duration: Span
    t0: Time = 0.0


class RampRef(Strict):
    """A straight line from ``start`` to ``end`` over [t0, t0 + duration] s, held outside."""

    type: Literal["ramp"]
    start: Value
    end: Value
    duration: Span
    t0: Time = 0.0


class StepRef(Strict):
    """A step from ``start`` to ``end`` at ``time`` s, smoothed over ``rise_time`` s (a minimum-jerk
    transition, so f_d' and f_d'' stay finite)."""

    type: Literal["step"]
    start: Value
    end: Value
    time: Time
    rise_time: Span = 0.01


class PiecewiseLinearRef(Strict):
    """Straight lines through (``times``, ``values``), held at the ends; ``times`` in s, strictly
    increasing."""

    type: Literal["piecewise_linear"]
    times: Annotated[list[Time], Field(min_length=2)]
    values: Annotated[list[Value], Field(min_length=2)]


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
    assumes (default: the contact's). Joint rates (eqs 19, 21): ``damping`` rho (m) of damped
    least squares near a singularity (default 0 for the analytic robots, where a singular
    Jacobian stops the run, and 0.05 for URDF arms); a redundant arm's ``joint_weights`` (one per
    driven joint, default 1; a larger weight lets that joint move more) and ``null_gain`` k0 (1/s)
    of its null-space return to the initial posture. ``type`` picks the controller: the paper's
    ``adaptive`` law, ``frozen`` (the same law, estimates held), or a classic baseline
    (``hybrid``, ``parallel``, ``impedance``; adaptive_contact.controller.baselines) with the
    position gains ``k_p`` (N/m), ``k_d`` (N s/m), ``k_dn`` (N s/m, the hybrid's damping along the
    normal), the force gains ``k_fp`` (1), ``k_fi`` (1/s), D as joint damping, and the normal it
    assumes: the initial ``estimate`` or, as an oracle, the ``true`` one."""

    alpha: Gain
    beta: Gain
    gamma: real(0, 1e12)
    k_f: real(0, 1e12)
    D: Annotated[list[Gain], Field(min_length=1)]
    Gamma: Annotated[list[Gain], Field(min_length=2, max_length=2)]
    Gamma_n: Annotated[list[Gain], Field(min_length=1)]
    epsilon: real(gt=0, lt=1) = 0.5
    mu: Exponent | None = None
    damping: real(0, 10) | None = None
    joint_weights: Annotated[list[Gain], Field(min_length=1)] | None = None
    null_gain: real(0, 1e4) = 1.0
    type: Literal["adaptive", "frozen", "hybrid", "parallel", "impedance"] = "adaptive"
    k_p: real(gt=0, hi=1e9) = 500.0
    k_d: real(0, 1e9) = 40.0
    k_dn: real(0, 1e9) = 20.0
    k_fp: real(0, 1e6) = 0.5
    k_fi: real(0, 1e6) = 10.0
    assumed_normal: Literal["estimate", "true"] = "estimate"


class Estimates(Strict):
    """Initial estimates: ``stiffness`` (k_s hat) or ``theta0``; ``theta1`` (m); the normal as
    ``normal_angle_deg`` (planar) or ``normal``; the force integral ``delta_F`` (N s)."""

    stiffness: Stiffness | None = None
    theta0: real(1e-12, 1e6) | None = None
    theta1: Length
    normal_angle_deg: Degrees | None = None
    normal: Vec | None = None
    delta_F: real(-1e9, 1e9) = 0.0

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

    noise_std: real(0, 1e6) = 0.0
    bias: Force = 0.0
    resolution: real(0, 1e6) = 0.0
    delay_samples: Annotated[Count, Field(ge=0, le=MAX_DELAY_SAMPLES)] = 0
    dropout_prob: real(0, 1) = 0.0
    spike_prob: real(0, 1) = 0.0
    spike_magnitude: real(0, 1e6) = 0.0
    nan_bursts: list[tuple[Time, Annotated[Count, Field(ge=1, le=10**9)]]] = []


class EncoderCfg(Strict):
    resolution: real(0, 1.0) = 0.0
    velocity_noise_std: real(0, 1e3) = 0.0


class Sensors(Strict):
    """Seeded sensor models (sampled-data mode only)."""

    seed: Annotated[Count, Field(ge=0, lt=2**63)] = 0
    force: ForceSensorCfg = ForceSensorCfg()
    encoder: EncoderCfg = EncoderCfg()


class Actuators(Strict):
    """Torque limit of the real actuators (N m or N), scalar or one per joint."""

    tau_max: Torque | list[Torque]


class Safety(Strict):
    """The controller's defences (see adaptive_contact.controller.safety.SafetyConfig).
    ``stiffness_limit`` (N/m at ``stiffness_limit_rate_hz``), or ``"analysis"``: the limit that
    the linearised sampled loop predicts at the scenario's own rate and sensor delay
    (``adaptive-contact margins``; computed when the scenario is built, once per scenario in a
    process)."""

    force_filter_hz: real(1e-3, MAX_RATE_HZ) | None = None
    max_invalid: Annotated[Count, Field(ge=1, le=10**9)] = 50
    recover_samples: Annotated[Count, Field(ge=1, le=10**9)] = 10
    supervise_contact: bool = True
    contact_lost_force: real(0, 1e6) = 0.5
    contact_lost_time: Time = 0.01
    contact_force: real(gt=0, hi=1e6) = 1.0
    approach_speed: real(gt=0, hi=1e3) = 0.002
    approach_gain: Gain = 100.0
    blend_time: Span = 0.05
    tau_max: Torque | list[Torque] | None = None
    anti_windup: bool = True
    leakage: real(0, 1e12) = 0.0
    stiffness_limit: Stiffness | Literal["analysis"] | None = None
    stiffness_limit_rate_hz: real(MIN_RATE_HZ, MAX_RATE_HZ) = 1000.0
    stiffness_warn_fraction: real(gt=0, hi=1) = 0.8


class Simulation(Strict):
    """``continuous`` (solve_ivp) or ``sampled`` (controller at rate_hz, ZOH torque)."""

    mode: Literal["continuous", "sampled"] = "continuous"
    duration: real(1e-6, MAX_DURATION_S) = 10.0
    rate_hz: real(MIN_RATE_HZ, MAX_RATE_HZ) = 1000.0
    rtol: real(1e-14, 1.0) = 1e-9
    atol: real(1e-300, 1.0) = 1e-12
    method: Literal["DOP853", "RK45", "Radau", "LSODA", "BDF", "RK23"] = "DOP853"
    output_dt: real(MIN_OUTPUT_DT_S, MAX_DURATION_S) = 1e-3
    plant_substeps: Annotated[Count, Field(ge=1, le=MAX_SUBSTEPS)] = 1
    jitter: real(0, lt=1) = 0.0
    seed: Annotated[Count, Field(ge=0, lt=2**63)] = 0


class Scenario(Strict):
    name: str = "unnamed"
    description: str = ""
    robot: Annotated[PlanarRobot | CartesianRobot | UrdfRobot, Field(discriminator="type")]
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
