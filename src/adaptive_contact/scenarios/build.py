"""From a validated :class:`Scenario` to the objects ``simulate`` takes, with the physical checks
that need more than one section (dimensions, contact at t = 0, reachability, the set S)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import contact as contact_mod
from .. import cost
from .. import trajectories as traj
from ..controller import AdaptiveController, Gains
from ..controller.law import SINGULARITY_TOL, task_measure
from ..controller.safety import SafetyConfig, SupervisedController
from ..errors import ScenarioError
from ..geometry import normal_from_angle
from ..plants import AnalyticPlant
from ..plants.sensors import Encoder, ForceSensor, Saturated, Sensed
from ..robots import CartesianRobot, PlanarTwoLink, effort_limit
from ..simulation import ContinuousTime, Initial, SampledData
from . import schema


@dataclass(frozen=True)
class Setup:
    """Everything one run needs, built from a scenario."""

    scenario: schema.Scenario
    robot: object
    contact: contact_mod.ContactModel
    references: traj.References
    controller: AdaptiveController
    plant: object
    initial: Initial
    mode: object
    duration: float

    def run(self, mode=None, engine: str = "reference", record: bool = True, criteria=None):
        """This set-up run by :func:`adaptive_contact.run`: a :class:`~adaptive_contact.RunRecord`."""
        from ..runner import run

        return run(self, mode, engine=engine, record=record, criteria=criteria)

    def simulate(self, mode=None, plant=None, progress=None):
        """The readable simulator on this set-up (or on ``plant`` instead of its own): the
        :class:`~adaptive_contact.SimulationResult` of :func:`adaptive_contact.simulate`
        (``progress``: see there)."""
        from ..simulation import simulate

        return simulate(
            plant or self.plant,
            self.controller,
            self.references,
            self.initial,
            self.duration,
            mode or self.mode,
            meta={
                "scenario": self.scenario.name,
                "mu": self.controller.mu,
                "robot": self.scenario.robot.type,
                **effort_limit(self.robot),
            },
            progress=progress,
        )


#: [controller] damping (m) of URDF arms when the scenario does not give it.
URDF_DAMPING = 0.05


def task_reference(position, robot, q0):
    """The position reference, followed by the rows a URDF arm appends to its task: a pose
    task's orientation coordinates (held at 0, the orientation R_ref) and the posture joints'
    initial values (UrdfRobot ``posture``)."""
    parts = [position]
    if getattr(robot, "pose", False):
        parts.append(traj.Constant(np.zeros(3)))
    idx = list(getattr(robot, "posture_index", ()))
    if idx:
        parts.append(traj.Constant(q0[idx]))
    return traj.Stacked(tuple(parts)) if len(parts) > 1 else position


def _pick_controller(sc, adaptive: AdaptiveController, contact, n0):
    """The scenario's ``[controller] type``: the adaptive law itself, or a baseline beside it
    (assuming the initial normal estimate n0, or the true normal)."""
    from ..controller.baselines import KINDS, BaselineController, BaselineGains, FrozenController

    c = sc.controller
    if c.type == "adaptive":
        return adaptive
    if c.type == "frozen":
        return FrozenController(adaptive)
    assert c.type in KINDS
    normal = contact.surface.normal if c.assumed_normal == "true" else n0
    gains = BaselineGains(c.k_p, c.k_d, c.k_fp, c.k_fi, np.asarray(c.D), c.k_dn)
    return BaselineController(c.type, adaptive.model, gains, normal, adaptive.radius, adaptive.mu)


def make_robot(cfg):
    if isinstance(cfg, schema.UrdfRobot):
        from ..robots.urdf import UrdfRobot

        return UrdfRobot(
            cfg.urdf,
            cfg.tip_frame,
            tuple(cfg.tip_offset),
            None if cfg.joints is None else tuple(cfg.joints),
            tuple(cfg.locked.items()),
            tuple(cfg.gravity),
            tuple(cfg.base_xyz),
            tuple(np.radians(cfg.base_rpy_deg)),
            tuple("xyz".index(a) for a in cfg.plane),
            tuple(cfg.posture),
            None if cfg.orientation_rpy_deg is None else tuple(np.radians(cfg.orientation_rpy_deg)),
        )
    if isinstance(cfg, schema.PlanarRobot):
        return PlanarTwoLink(
            cfg.link_lengths, cfg.masses, cfg.com_distances, cfg.inertias, cfg.gravity, cfg.base
        )
    offset = tuple(cfg.offset) if cfg.offset is not None else None
    return CartesianRobot(tuple(cfg.masses), cfg.gravity, offset)


def _components(v, d, what):
    """The list ``v`` as a d-vector, or a ScenarioError naming ``what``."""
    a = np.asarray(v, dtype=float)
    if a.shape != (d,):
        raise ScenarioError(f"{what} needs {d} components for this robot, got {a.size}")
    return a


def _vec(v, d, what):
    """``v`` as a d-vector: a number stands for the same value on every axis."""
    return _components(v, d, what) if isinstance(v, list) else np.full(d, float(v))


def _direction(v, d, what):
    """``v`` as a unit d-vector, or a ScenarioError naming ``what``."""
    a = _components(v, d, what)
    norm = float(np.linalg.norm(a))
    if not norm > 1e-9:
        raise ScenarioError(f"{what} must be a non-zero vector, got {a.tolist()}")
    return a / norm


def make_trajectory(cfg, d, what):
    """A trajectory with scalar (d = 0) or d-vector values."""
    conv = (lambda v: float(np.asarray(v))) if d == 0 else (lambda v: _vec(v, d, what))
    if d == 0:
        for name in ("value", "offset", "amplitude", "start", "end", "phase_deg"):
            if isinstance(getattr(cfg, name, 0.0), list):
                raise ScenarioError(f"{what} {name} must be a number, got a list")
    if isinstance(cfg, schema.ConstantRef):
        return traj.Constant(conv(cfg.value))
    if isinstance(cfg, schema.SinusoidRef):
        return traj.Sinusoid(
            conv(cfg.offset), conv(cfg.amplitude), cfg.omega, np.radians(conv(cfg.phase_deg))
        )
    if isinstance(cfg, schema.StepRef):
        return traj.MinimumJerk(conv(cfg.start), conv(cfg.end), cfg.rise_time, cfg.time)
    if isinstance(cfg, schema.RampRef):
        return traj.PiecewiseLinear((cfg.t0, cfg.t0 + cfg.duration), (conv(cfg.start), conv(cfg.end)))
    if isinstance(cfg, schema.PiecewiseLinearRef):
        if d == 0 and any(isinstance(v, list) for v in cfg.values):
            raise ScenarioError(f"{what} values must be numbers, got a list")
        return traj.PiecewiseLinear(tuple(cfg.times), tuple(conv(v) for v in cfg.values))
    if isinstance(cfg, schema.SumRef):
        terms = enumerate(cfg.terms)
        return traj.Sum(tuple(make_trajectory(term, d, f"{what} term {i}") for i, term in terms))
    return traj.MinimumJerk(conv(cfg.start), conv(cfg.end), cfg.duration, cfg.t0)


def make_events(cfg: schema.Surface, d: int):
    events = []
    for ev in cfg.events:
        if isinstance(ev, schema.ShiftEvent):
            events.append(contact_mod.SurfaceShift(ev.start, ev.duration, ev.distance))
        elif isinstance(ev, schema.StiffnessEvent):
            events.append(contact_mod.StiffnessChange(ev.time, ev.stiffness))
        else:
            what = "[surface.events] a rotation"
            if d == 3 and ev.axis is None:
                raise ScenarioError(f"{what} of a 3-D surface needs an axis = [x, y, z]")
            if d == 2 and ev.axis is not None:
                raise ScenarioError(f"{what} of a planar surface turns in the plane: drop its axis")
            axis = None if ev.axis is None else _direction(ev.axis, d, f"{what}'s axis")
            pivot = None if ev.pivot is None else _vec(ev.pivot, d, f"{what}'s pivot")
            events.append(
                contact_mod.SurfaceRotation(ev.start, ev.duration, np.radians(ev.rate_deg_s), pivot, axis)
            )
    return tuple(events)


def make_contact(sc: schema.Scenario, d: int) -> contact_mod.ContactModel:
    s = sc.surface
    if s.angle_deg is not None:
        if d != 2:
            raise ScenarioError("[surface] angle_deg is for planar robots; give normal = [x, y, z]")
        n = normal_from_angle(np.radians(s.angle_deg))
    else:
        n = _direction(s.normal, d, "[surface] normal")
    point = np.asarray(s.point, dtype=float)
    if point.size != d:
        raise ScenarioError(f"[surface] point needs {d} components, got {point.size}")
    return contact_mod.ContactModel(
        contact_mod.FlatSurface(n, point),
        sc.fingertip.radius,
        sc.contact.stiffness,
        sc.contact.exponent,
        make_events(s, d),
    )


def initial_joints(sc: schema.Scenario, robot, contact) -> np.ndarray:
    ini = sc.initial
    n = robot.n_joints
    if ini.contact_point is not None:
        pc = np.asarray(ini.contact_point, dtype=float)
        if pc.size != robot.position_dim:
            raise ScenarioError(f"[initial] contact_point needs {robot.position_dim} components")
        surf = contact.surface
        off = float(surf.normal @ (pc - surf.point))
        if abs(off) > 1e-6:
            raise ScenarioError(
                f"[initial] contact_point {pc.tolist()} is {off * 1e3:.3f} mm off the surface; "
                "it must lie on the surface (n_s^T p_c = n_s^T p_s)"
            )
        dx0 = contact.deformation_for_force(ini.force)
        if dx0 >= contact.radius:
            raise ScenarioError(
                f"[initial] force {ini.force} N needs a deformation of {dx0 * 1e3:.2f} mm, more "
                f"than the fingertip radius {contact.radius * 1e3:.2f} mm"
            )
        p_t = pc - (contact.radius - dx0) * surf.normal
        seed = ini.elbow
        if ini.ik_seed_deg is not None:
            if len(ini.ik_seed_deg) != n or sc.robot.type != "urdf":
                raise ScenarioError(
                    f"[initial] ik_seed_deg is for URDF arms, one value per driven joint ({n})"
                )
            seed = np.radians(ini.ik_seed_deg)
        q0 = robot.inverse_kinematics(p_t, seed)
    elif ini.joint_angles_deg is not None:
        q0 = np.radians(np.asarray(ini.joint_angles_deg, dtype=float))
    else:
        q0 = np.asarray(ini.joints, dtype=float)
    if q0.size != n:
        raise ScenarioError(f"[initial] needs {n} joint values for this robot, got {q0.size}")
    return q0


def wrap_real_loop(sc: schema.Scenario, plant, controller, n: int):
    """Sensor and actuator wrappers around the plant, and the defences around the controller."""
    if sc.sensors is not None:
        fs, enc = sc.sensors.force, sc.sensors.encoder
        plant = Sensed(
            plant,
            ForceSensor(
                fs.noise_std,
                fs.bias,
                fs.resolution,
                fs.delay_samples,
                fs.dropout_prob,
                fs.spike_prob,
                fs.spike_magnitude,
                tuple(tuple(b) for b in fs.nan_bursts),
            ),
            Encoder(enc.resolution, enc.velocity_noise_std),
            sc.sensors.seed,
            1.0 / sc.simulation.rate_hz,
        )
    if sc.actuators is not None:
        tau = sc.actuators.tau_max
        if isinstance(tau, list) and len(tau) != n:
            raise ScenarioError(f"[actuators] tau_max needs {n} entries, got {len(tau)}")
        plant = Saturated(plant, tuple(tau) if isinstance(tau, list) else tau)
    if sc.safety is not None:
        cfg = sc.safety.model_dump()
        if isinstance(cfg["tau_max"], list):
            if len(cfg["tau_max"]) != n:
                raise ScenarioError(f"[safety] tau_max needs {n} entries, got {len(cfg['tau_max'])}")
            cfg["tau_max"] = tuple(cfg["tau_max"])
        if cfg["stiffness_limit"] == "analysis":
            from ..margins import cached_stiffness_limit

            cfg["stiffness_limit"] = cached_stiffness_limit(sc)
            cfg["stiffness_limit_rate_hz"] = sc.simulation.rate_hz
        controller = SupervisedController(controller, SafetyConfig(**cfg))
    return plant, controller


def build(sc: schema.Scenario) -> Setup:
    """Robot, contact, references, controller, plant and initial state of a scenario.

    Raises ScenarioError, naming the scenario, for set-ups that validate field by field but
    make no physical sense together.
    """
    try:
        return _build(sc)
    except ScenarioError as exc:
        if "(scenario " in str(exc):
            raise
        raise ScenarioError(f"{exc} (scenario {sc.name})") from None


def _build(sc: schema.Scenario) -> Setup:
    robot = make_robot(sc.robot)
    d, n = robot.position_dim, robot.n_joints
    if n < robot.task_dim:
        raise ScenarioError(
            f"[robot] the arm drives {n} joints but the task has {robot.task_dim} coordinates: it "
            "cannot serve this task; drive more joints ([robot] joints) or use a position task"
        )
    contact = make_contact(sc, d)
    q0 = initial_joints(sc, robot, contact)
    qd0 = (
        np.zeros(n)
        if sc.initial.joint_velocities is None
        else np.asarray(sc.initial.joint_velocities, dtype=float)
    )
    if qd0.size != n:
        raise ScenarioError(f"[initial] joint_velocities needs {n} entries, got {qd0.size}")

    p0 = robot.fk(q0)
    dx0 = contact.deformation(p0, 0.0)
    if not dx0 > 0:
        raise ScenarioError(
            f"the fingertip is not in contact at t = 0: deformation {dx0 * 1e3:.3f} mm <= 0 "
            f"(tip at {np.round(p0, 5).tolist()}); move the initial pose or the surface"
        )
    c = sc.controller
    weights = np.ones(n) if c.joint_weights is None else np.asarray(c.joint_weights, dtype=float)
    if weights.size != n:
        raise ScenarioError(f"[controller] joint_weights needs {n} entries, one per driven joint")
    jm0 = task_measure(robot.jacobian(q0), weights)
    if jm0 < SINGULARITY_TOL:
        raise ScenarioError(
            f"the initial pose q = {np.round(q0, 4).tolist()} is singular (Jacobian measure "
            f"{jm0:.2e}); start away from stretched or folded poses ([initial] joints)"
        )

    if len(c.D) != n:
        raise ScenarioError(f"[controller] D needs {n} entries (diagonal), got {len(c.D)}")
    if len(c.Gamma_n) != d:
        raise ScenarioError(f"[controller] Gamma_n needs {d} entries, got {len(c.Gamma_n)}")
    gains = Gains(
        c.alpha,
        c.beta,
        c.gamma,
        c.k_f,
        np.asarray(c.D),
        np.asarray(c.Gamma),
        np.asarray(c.Gamma_n),
        c.epsilon,
        c.damping if c.damping is not None else (URDF_DAMPING if sc.robot.type == "urdf" else 0.0),
        weights,
        c.null_gain,
    )
    mu = c.mu if c.mu is not None else sc.contact.exponent
    rest = q0.copy() if n > robot.task_dim else None
    # A URDF arm's terms come from Pinocchio in a few microseconds; its law runs compiled (the
    # same kernels), so that the plain-Python law does not dominate its step.
    compiled = sc.robot.type == "urdf"
    controller = AdaptiveController(robot, gains, sc.fingertip.radius, mu, rest, compiled)
    e = sc.estimates
    if e.normal_angle_deg is not None:
        if d != 2:
            raise ScenarioError("[estimates] normal_angle_deg is for planar robots; give normal")
        n0 = normal_from_angle(np.radians(e.normal_angle_deg))
    else:
        n0 = np.asarray(e.normal, dtype=float)
    controller = base_controller = _pick_controller(sc, controller, contact, n0)
    theta0 = e.theta0 if e.theta0 is not None else e.stiffness ** (-1.0 / mu)
    try:
        state0 = controller.init([theta0, e.theta1], n0, e.delta_F)
    except ScenarioError as exc:
        raise ScenarioError(f"[estimates] {exc}") from None
    n_true = contact.surface.normal
    if float(n0 @ n_true) < c.epsilon:
        ang = np.degrees(np.arccos(np.clip(n0 @ n_true / np.linalg.norm(n0), -1, 1)))
        raise ScenarioError(
            f"[estimates] the set S = {{n0^T n >= epsilon = {c.epsilon}}} does not contain the "
            f"true normal (n0^T n_s = {float(n0 @ n_true):.4f}, {ang:.1f} deg apart); "
            "lower [controller] epsilon or improve the initial normal estimate"
        )

    refs = traj.References(
        make_trajectory(sc.reference.force, 0, "[reference.force]"),
        task_reference(make_trajectory(sc.reference.position, d, "[reference.position]"), robot, q0),
    )
    sim = sc.simulation
    grid = np.linspace(0.0, sim.duration, 2001)
    f_grid = traj.values(refs.force, grid)  # all at once: time by time, this took 5 of a build's 6 ms
    fmin = float(np.min(f_grid))
    if not fmin > 1e-9 * max(1.0, float(np.max(np.abs(f_grid)))):  # at or near 0: time by time, as `at`
        fmin = min(refs.force.at(t)[0] for t in grid)
    if not fmin > 0:
        raise ScenarioError(
            f"[reference.force] f_d(t) must stay > 0 N (the controller presses), min {fmin:.4g} N"
        )
    plant = AnalyticPlant(robot, contact, sim.plant_substeps)
    plant, controller = wrap_real_loop(sc, plant, controller, n)
    if controller is not base_controller:
        state0 = controller.init(state0.theta_hat, state0.n_hat, state0.delta_F)
    if sim.mode == "continuous":
        if sc.sensors is not None or sc.safety is not None or sc.actuators is not None or sim.jitter:
            raise ScenarioError(
                "[simulation] sensors, actuators, safety and jitter model a real sampled loop: "
                'set [simulation] mode = "sampled"'
            )
        mode = ContinuousTime(sim.rtol, sim.atol, sim.method, sim.output_dt)
    else:
        mode = SampledData(sim.rate_hz, sim.jitter, sim.seed)
    setup = Setup(sc, robot, contact, refs, controller, plant, Initial(q0, qd0, state0), mode, sim.duration)
    cost.check(cost.estimate(setup, record=False))  # the run's length; its memory depends on the engine
    return setup
