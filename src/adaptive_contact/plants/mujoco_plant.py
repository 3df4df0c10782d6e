"""MuJoCo plant: the scenario's robot and contact simulated by the MuJoCo physics engine.

MuJoCo plays the real robot: the controller keeps its own analytic model of the arm and sees
only (q, qd, f, t). The MJCF is generated here from the robot and contact models (no XML files
to drift out of date).

Frames. Paper coordinates are the base frame of :mod:`adaptive_contact.robots` (planar: x, y
with gravity along -y; Cartesian 3-D: x, y, z with gravity along -z). MuJoCo's world frame has
gravity along -Z, so a planar paper vector (x, y) is embedded as (X, Y, Z) = (x, 0, y) and the
planar hinge axes point along -Y (so that positive q turns x towards y, as in the paper). A 3-D
robot keeps its axes. :func:`embedding` (3, d) maps a paper vector into MuJoCo's world frame.

Contact. The fingertip is a sphere of radius r centred on the rigid tip p_t = fk(q); the surface
is a plane geom on a mocap body, placed from ``contact.surface_at(t)`` before every MuJoCo step.
MuJoCo's contact distance is dist = n_s^T (p_s - p_t) - r = -dx, eq. (2). MuJoCo's soft
constraint gives, for the normal row with impedance d and diagonal approximation A_hat
(``efc_diagA``, the inverse inertia MuJoCo attributes to the contact, 1/kg):

    R = (1 - d)/d * A_hat,   a_ref = -B v - K d pos,   f = (a_ref - a_1) / R,

with, in MuJoCo's *direct* format solref = (-k_mj, -b_mj) and solimp = (d, d, ...),
K = k_mj / d^2 and B = b_mj / d (pos = -dx, v = -d(dx)/dt). In static equilibrium (a_1 = 0)
the force is therefore f = k_mj/((1 - d) A_hat) dx + b_mj/((1 - d) A_hat) d(dx)/dt, a linear
spring-damper, and

    solref = (-k_s (1 - d) A_hat, -b_s (1 - d) A_hat)

realises the scenario's stiffness k_s (N/m) and damping b_s (N s/m) exactly at equilibrium.
Away from equilibrium MuJoCo's force carries an extra -a_1/R term: the contact behaves as if
d/((1 - d) A_hat) kg were added along the normal (2.1e-4 kg at the default d = 1e-4, 0.07 % of
the paper arm's normal inertia 1/A = 0.33 kg, A the exact inverse inertia). A zero-velocity
reading with no load sees f = K_eff dx R/(A + R), short of K_eff dx by the same 0.07 %.
See docs/mujoco.md for the measured numbers.

A force law with exponent mu != 1 (f = k_s dx^mu) is realised by setting the secant stiffness
k_s dx^(mu - 1) before every MuJoCo step (MuJoCo's reference acceleration is linear in dx).

Friction (the paper's model has none) is an elliptic cone of coefficient ``friction`` with
MuJoCo's soft friction made stiff: impratio is chosen so that the friction rows' R is
``friction_softness`` * A_hat, and their reference acceleration is -``friction_rate`` * v_t.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np


def _prefer_headless_gl():
    """Without a display MuJoCo's default OpenGL backend (GLFW) cannot start, and the backend is
    fixed when ``mujoco`` is first imported: default MUJOCO_GL to EGL there. The physics does not
    use OpenGL; this only lets :mod:`adaptive_contact.animation` render offscreen."""
    headless = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if sys.platform.startswith("linux") and headless and "mujoco" not in sys.modules:
        os.environ.setdefault("MUJOCO_GL", "egl")


_prefer_headless_gl()

import mujoco  # noqa: E402

from ..contact import (  # noqa: E402
    ContactModel,
    FlatSurface,
    StiffnessChange,
    SurfaceRotation,
    SurfaceShift,
)
from ..controller import Measurement  # noqa: E402
from ..errors import ScenarioError  # noqa: E402
from ..robots import CartesianRobot, PlanarTwoLink, effort_limit  # noqa: E402
from .base import PlantWrapper  # noqa: E402

# Default impedance d of the contact (solimp[0] = solimp[1] = d). Smaller d makes MuJoCo's contact
# closer to a pure spring (less virtual normal mass); 1e-4 is MuJoCo's lower bound (mjMINIMP).
IMPEDANCE = 1e-4
# Secant stiffness for mu != 1 needs a deformation to divide by: below this (m) it is held.
_DX_FLOOR = 1e-9
# Visual sizes (m) of the generated model; they do not change the dynamics.
_LINK_RADIUS = (0.012, 0.009)
_SURFACE_HALF = {2: (0.6, 0.15, 0.06), 3: (0.35, 0.35, 0.03)}


def embedding(d: int) -> np.ndarray:
    """(3, d) matrix mapping a paper base-frame vector into MuJoCo's world frame.

    d = 2: (x, y) -> (x, 0, y) (paper's vertical plane onto MuJoCo's X-Z, gravity -y -> -Z).
    d = 3: identity.
    """
    if d == 2:
        return np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    if d == 3:
        return np.eye(3)
    raise ScenarioError(f"the MuJoCo plant supports 2-D and 3-D positions, got d = {d}")


def frame_quat(z_axis: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the shortest rotation taking the world Z axis onto
    ``z_axis`` (MuJoCo world frame). For a planar model (z_axis in the X-Z plane) it turns about
    Y, so the frame's y axis stays the out-of-plane axis."""
    a, b, c = (float(v) for v in z_axis / np.linalg.norm(z_axis))
    if c < -1.0 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])  # half turn about X
    # q = (1 + Z.z, Z x z) normalised, Z x z = (-b, a, 0)
    w = 1.0 + c
    norm = math.sqrt(w * w + a * a + b * b)
    return np.array([w / norm, -b / norm, a / norm, 0.0])


def _fmt(v) -> str:
    return " ".join(f"{float(a):.17g}" for a in np.atleast_1d(v))


def solref_for(
    stiffness: float, damping: float, diag_approx: float, impedance: float = IMPEDANCE
) -> tuple[float, float]:
    """Direct-format solref (-k_mj, -b_mj) realising a static stiffness (N/m) and damping (N s/m).

    ``diag_approx``: MuJoCo's A_hat for the contact's normal row (1/kg); ``impedance``: the
    constant d of solimp. Inverse of :func:`realised_stiffness`.
    """
    scale = (1.0 - impedance) * diag_approx
    return -stiffness * scale, -damping * scale


def realised_stiffness(solref0: float, diag_approx: float, impedance: float = IMPEDANCE) -> float:
    """Static stiffness (N/m) MuJoCo realises for a direct solref[0] = -k_mj, at equilibrium."""
    return -solref0 / ((1.0 - impedance) * diag_approx)


@dataclass(frozen=True)
class MujocoOptions:
    """Numerical settings of the MuJoCo plant.

    timestep: MuJoCo's step h (s); each control period dt is split into round(dt/h) steps.
    integrator: "euler" (semi-implicit), "rk4", "implicit" or "implicitfast".
    impedance: the contact's constant solimp d, in [1e-4, 0.9999].
    contact_damping: b_s (N s/m) of the contact (the paper's model has none).
    friction: Coulomb coefficient between fingertip and surface (0: frictionless, condim 1).
    friction_softness: R of the friction rows relative to A_hat (smaller is stickier).
    friction_rate: 1/s, rate at which sticking friction removes tangential velocity.
    """

    timestep: float = 1e-4
    integrator: str = "euler"
    impedance: float = IMPEDANCE
    contact_damping: float = 0.0
    friction: float = 0.0
    friction_softness: float = 0.01
    friction_rate: float = 1000.0

    def __post_init__(self):
        if not self.timestep > 0:
            raise ScenarioError(f"MuJoCo timestep must be > 0 s, got {self.timestep}")
        if self.integrator not in _INTEGRATORS:
            raise ScenarioError(
                f"MuJoCo integrator must be one of {sorted(_INTEGRATORS)}, got {self.integrator!r}"
            )
        if not 1e-4 <= self.impedance <= 0.9999:
            raise ScenarioError(f"contact impedance d must be in [1e-4, 0.9999], got {self.impedance}")
        if not self.contact_damping >= 0:
            raise ScenarioError(f"contact damping must be >= 0 N s/m, got {self.contact_damping}")
        if not self.friction >= 0:
            raise ScenarioError(f"friction coefficient must be >= 0, got {self.friction}")
        if not self.friction_softness > 0 or not self.friction_rate > 0:
            raise ScenarioError(
                "friction_softness and friction_rate must be > 0, got "
                f"{self.friction_softness} and {self.friction_rate}"
            )
        stable = self.friction_rate * self.timestep
        if self.friction > 0 and stable >= 1.0:
            raise ScenarioError(
                f"friction_rate * timestep = {stable:.3g} must be < 1 for a stable "
                "explicit friction update; lower friction_rate or the timestep"
            )

    @property
    def impratio(self) -> float:
        """MuJoCo's impratio = R_normal / R_friction giving R_friction = friction_softness A_hat."""
        return (1.0 - self.impedance) / (self.impedance * self.friction_softness)


_INTEGRATORS = {"euler": "Euler", "rk4": "RK4", "implicit": "implicit", "implicitfast": "implicitfast"}


def mjcf(robot, contact: ContactModel, options: MujocoOptions = MujocoOptions()) -> str:
    """MJCF text of the robot pressed on the contact's surface (MuJoCo world frame, SI units).

    The solref written here is a placeholder: :class:`MujocoPlant` sets it from the compiled
    model's A_hat and from ``contact.stiffness_at(t)`` before every step.
    """
    from ..robots.urdf import UrdfRobot

    if not isinstance(robot, PlanarTwoLink | CartesianRobot | UrdfRobot):
        raise ScenarioError(
            "the MuJoCo plant supports PlanarTwoLink, CartesianRobot and UrdfRobot, got "
            f"{type(robot).__name__}"
        )
    d = robot.position_dim
    if d != contact.dim:
        raise ScenarioError(f"robot positions are {d}-D but the surface is {contact.dim}-D")
    if isinstance(robot, UrdfRobot) and robot.axes != (0, 1, 2):
        raise ScenarioError('the MuJoCo plant takes URDF arms with 3-D tasks (plane = "xyz")')
    E = embedding(d)
    if isinstance(robot, UrdfRobot):
        gravity = np.asarray(robot.gravity_world, dtype=float)
    else:
        gravity = np.array(
            [0.0, 0.0, -float(robot.params[8] if isinstance(robot, PlanarTwoLink) else robot.g0)]
        )
    o = options
    r = contact.radius
    imp = o.impedance
    if o.friction > 0:
        condim, fric = 3, f"{o.friction:.17g} {o.friction:.17g} 0 0 0"
        solreffriction = f'solreffriction="0 {-o.friction_rate * imp:.17g}"'
    else:
        condim, fric, solreffriction = 1, "0 0 0 0 0", ""
    bodies = _robot_bodies(robot, r)
    surf = contact.surface
    sx, sy, sz = _SURFACE_HALF[d]
    quat = _fmt(frame_quat(-(E @ surf.normal)))  # plane z axis: outward, -n_s
    camera = _camera(robot, contact)
    return f"""<mujoco model="adaptive_contact">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{o.timestep:.17g}" gravity="{_fmt(gravity)}" integrator="{_INTEGRATORS[o.integrator]}"
          cone="elliptic" impratio="{o.impratio:.17g}">
    <flag warmstart="disable" island="disable"/>
  </option>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.4 0.4 0.4"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="1 1 1" rgb2="0.82 0.86 0.92"
             width="64" height="64"/>
  </asset>
  <worldbody>
    <light pos="0.3 -1.5 1.5" dir="0 1 -1" diffuse="0.6 0.6 0.6" castshadow="false"/>
    {camera}
    <body name="surface" mocap="true" pos="{_fmt(E @ surf.point)}" quat="{quat}">
      <geom name="surface" type="plane" size="0 0 0.05" rgba="0.55 0.6 0.7 0" contype="0" conaffinity="0"/>
      <geom name="surface_solid" type="box" size="{sx} {sy} {sz}" pos="0 0 {-sz}" rgba="0.42 0.48 0.6 1"
            contype="0" conaffinity="0"/>
    </body>
{bodies}
  </worldbody>
  <contact>
    <pair name="fingertip_surface" geom1="fingertip" geom2="surface" condim="{condim}" friction="{fric}"
          solref="-1 0" {solreffriction} solimp="{imp:.17g} {imp:.17g} 0.001 0.5 2" margin="0" gap="0"/>
  </contact>
</mujoco>
"""


_AXES = {"X": "1 0 0", "Y": "0 1 0", "Z": "0 0 1"}


def _urdf_bodies(robot, r: float) -> str:
    """The <body> tree of a URDF arm, written from the Pinocchio model that :class:`UrdfRobot`
    built from the URDF (locked joints already folded into their parents): each joint's
    placement, axis and the inertia of the links it carries, and the fingertip sphere at the tip
    frame. MuJoCo and Pinocchio then hold the same rigid-body model (no meshes are needed)."""
    import pinocchio as pin

    model = robot.model
    children: dict[int, list[int]] = {}
    for j in range(1, model.njoints):
        children.setdefault(int(model.parents[j]), []).append(j)
    tip = model.frames[robot.tip_id]

    def body(j: int, indent: str) -> list[str]:
        place = model.jointPlacements[j]
        quat = pin.Quaternion(place.rotation).coeffs()  # x, y, z, w
        kind = model.joints[j].shortname()
        if kind[-2:-1] not in ("R", "P") or kind[-1] not in _AXES:
            raise ScenarioError(f"the MuJoCo plant takes joints about a frame axis; {kind} is not one")
        jtype = "hinge" if kind[-2] == "R" else "slide"
        inertia = model.inertias[j]
        mass = max(float(inertia.mass), 1e-9)
        I = np.asarray(inertia.inertia, dtype=float) + (1e-12 if inertia.mass < 1e-9 else 0.0) * np.eye(3)
        full = f"{I[0, 0]:.17g} {I[1, 1]:.17g} {I[2, 2]:.17g} {I[0, 1]:.17g} {I[0, 2]:.17g} {I[1, 2]:.17g}"
        out = [
            f'{indent}<body name="{model.names[j]}" pos="{_fmt(place.translation)}" '
            f'quat="{quat[3]:.17g} {quat[0]:.17g} {quat[1]:.17g} {quat[2]:.17g}">',
            f'{indent}  <joint name="q{j}" type="{jtype}" axis="{_AXES[kind[-1]]}"/>',
            f'{indent}  <inertial pos="{_fmt(inertia.lever)}" mass="{mass:.17g}" fullinertia="{full}"/>',
            f'{indent}  <geom type="sphere" size="0.03" rgba="0.85 0.45 0.2 1" contype="0" conaffinity="0"/>',
        ]
        links = [model.jointPlacements[c].translation for c in children.get(j, [])]
        if tip.parentJoint == j:
            links.append(tip.placement.translation)
        for end in links:  # the link drawn as a capsule from this joint to the next (or the tip)
            if np.linalg.norm(end) > 1e-6:
                out.append(
                    f'{indent}  <geom type="capsule" fromto="0 0 0 {_fmt(end)}" size="0.022" '
                    'rgba="0.85 0.45 0.2 1" contype="0" conaffinity="0"/>'
                )
        if tip.parentJoint == j:
            out.append(
                f'{indent}  <geom name="fingertip" type="sphere" pos="{_fmt(tip.placement.translation)}" '
                f'size="{r:.17g}" rgba="0.2 0.2 0.2 0.45" contype="0" conaffinity="0"/>'
            )
        for c in children.get(j, []):
            out.extend(body(c, indent + "  "))
        out.append(f"{indent}</body>")
        return out

    lines = []
    for j in children.get(0, []):
        lines.extend(body(j, "    "))
    return "\n".join(lines)


def _robot_bodies(robot, r: float) -> str:
    """The robot's <body> tree, in MuJoCo's world frame."""
    from ..robots.urdf import UrdfRobot

    if isinstance(robot, UrdfRobot):
        return _urdf_bodies(robot, r)
    if isinstance(robot, PlanarTwoLink):
        l1, l2, m1, m2, lc1, lc2, I1, I2 = (float(v) for v in robot.params[:8])
        bx, by = (float(v) for v in robot.params[9:11])
        # Uniform rods: the hinge axis (-Y) carries I_i; the rod axis a negligible inertia.
        # MuJoCo needs positive principal inertias obeying the triangle inequality.
        i1, i2 = max(I1, 1e-12), max(I2, 1e-12)
        a1, a2 = min(1e-9, i1), min(1e-9, i2)
        return f"""    <geom name="base" type="cylinder" pos="{bx:.17g} 0 {by:.17g}" zaxis="0 1 0"
          size="0.02 0.015" rgba="0.3 0.3 0.35 1" contype="0" conaffinity="0"/>
    <body name="link1" pos="{bx:.17g} 0 {by:.17g}">
      <joint name="q1" type="hinge" axis="0 -1 0"/>
      <inertial pos="{lc1:.17g} 0 0" mass="{m1:.17g}" diaginertia="{a1:.17g} {i1:.17g} {i1:.17g}"/>
      <geom type="capsule" fromto="0 0 0 {l1:.17g} 0 0" size="{_LINK_RADIUS[0]}" rgba="0.85 0.45 0.2 1"
            contype="0" conaffinity="0"/>
      <body name="link2" pos="{l1:.17g} 0 0">
        <joint name="q2" type="hinge" axis="0 -1 0"/>
        <inertial pos="{lc2:.17g} 0 0" mass="{m2:.17g}" diaginertia="{a2:.17g} {i2:.17g} {i2:.17g}"/>
        <geom type="capsule" fromto="0 0 0 {l2:.17g} 0 0" size="{_LINK_RADIUS[1]}" rgba="0.9 0.6 0.25 1"
              contype="0" conaffinity="0"/>
        <geom name="fingertip" type="sphere" pos="{l2:.17g} 0 0" size="{r:.17g}" rgba="0.2 0.2 0.2 0.45"
              contype="0" conaffinity="0"/>
      </body>
    </body>"""
    if isinstance(robot, CartesianRobot):
        n = robot.n_joints
        E = embedding(n)
        masses = np.asarray(robot.masses, dtype=float)
        offset = np.asarray(robot.params[n + 1 :], dtype=float)
        order = _cartesian_order(masses)
        sorted_m = masses[order]
        # Chain in decreasing mass: M_ii = mass downstream of joint i = masses[i], and gravity on
        # the vertical axis is (its downstream mass) g0 = m_vertical g0, as in cartesian_terms.
        body_m = np.append(sorted_m[:-1] - sorted_m[1:], sorted_m[-1])
        lines, indent = [], "    "
        for k, i in enumerate(order):
            pos = _fmt(E @ offset) if k == 0 else "0 0 0"
            lines.append(f'{indent}<body name="axis{i + 1}" pos="{pos}">')
            lines.append(f'{indent}  <joint name="q{i + 1}" type="slide" axis="{_fmt(E[:, i])}"/>')
            lines.append(
                f'{indent}  <inertial pos="0 0 0" mass="{max(body_m[k], 1e-12):.17g}" '
                'diaginertia="1e-9 1e-9 1e-9"/>'
            )
            indent += "  "
        lines.append(
            f'{indent}<geom name="fingertip" type="sphere" size="{r:.17g}" '
            'rgba="0.2 0.2 0.2 0.45" contype="0" conaffinity="0"/>'
        )
        lines.append(
            f'{indent}<geom type="capsule" fromto="0 0 {r:.17g} 0 0 0.25" size="{_LINK_RADIUS[1]}" '
            'rgba="0.85 0.45 0.2 1" contype="0" conaffinity="0"/>'
        )
        for _ in order:
            indent = indent[:-2]
            lines.append(f"{indent}</body>")
        return "\n".join(lines)
    raise ScenarioError(
        f"the MuJoCo plant supports PlanarTwoLink and CartesianRobot, got {type(robot).__name__}"
    )


def _camera(robot, contact: ContactModel) -> str:
    """The <camera name="side"> element (MuJoCo world frame) framing the base and the surface.

    Planar robots: orthographic, looking along +Y at the plane of motion. 3-D robots: a
    perspective view from the front-right, above.
    """
    E = embedding(robot.position_dim)
    if isinstance(robot, PlanarTwoLink):
        base = np.asarray(robot.params[9:11], dtype=float)
        reach = float(robot.params[0] + robot.params[1])
        centre = E @ (0.5 * (base + contact.surface.point))
        pos = centre + np.array([0.0, -1.5, 0.0])
        return (
            f'<camera name="side" pos="{_fmt(pos)}" xyaxes="1 0 0 0 0 1" projection="orthographic" '
            f'fovy="{1.5 * max(reach, 0.2):.6g}"/>'
        )
    from ..robots.urdf import UrdfRobot

    centre = E @ contact.surface.point
    distance = 1.1
    if isinstance(robot, UrdfRobot):  # an arm: frame its base and the surface together
        base = np.asarray(robot.model.jointPlacements[1].translation, dtype=float)
        distance = 1.1 + 1.6 * float(np.linalg.norm(centre - base))
        centre = 0.5 * (centre + base)
    eye = centre + distance * np.array([0.45, -0.75, 0.5])
    z_cam = (eye - centre) / np.linalg.norm(eye - centre)  # the camera looks along -z_cam
    x_cam = np.cross([0.0, 0.0, 1.0], z_cam)
    x_cam /= np.linalg.norm(x_cam)
    y_cam = np.cross(z_cam, x_cam)
    return f'<camera name="side" pos="{_fmt(eye)}" xyaxes="{_fmt(x_cam)} {_fmt(y_cam)}" fovy="45"/>'


def _cartesian_order(masses: np.ndarray) -> np.ndarray:
    """Joint order of the generated Cartesian chain: decreasing mass (stable for ties)."""
    return np.argsort(-masses, kind="stable")


class MujocoPlant:
    """A robot in contact simulated by MuJoCo. State x = [q, qd, u_held] (3n floats).

    q, qd in the robot model's joint order (rad, rad/s or m, m/s); u_held (N m or N) is the
    torque applied over the period that ended at x (zero after ``reset``), so that ``measure``
    reads the contact force MuJoCo computes under the torque being applied. ``robot`` and
    ``contact`` are the true models (the simulator reads V, W and n_s from them). Every call
    sets MuJoCo's state from x first, so results depend on x and t only.
    """

    ideal = True  # measure() is MuJoCo's own state and contact force

    def __init__(self, robot, contact: ContactModel, options: MujocoOptions = MujocoOptions()):
        self.robot = robot
        self.contact = contact
        self.options = options
        self.xml = mjcf(robot, contact, options)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self._data = mujoco.MjData(self.model)
        m = self.model
        n = robot.n_joints
        self._E = embedding(robot.position_dim)
        names = [f"q{i + 1}" for i in range(n)]
        jnt = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, s) for s in names]
        self._qadr = np.array([m.jnt_qposadr[j] for j in jnt])
        self._vadr = np.array([m.jnt_dofadr[j] for j in jnt])
        self._tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "fingertip")
        self._surf_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "surface")
        surf_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "surface")
        self._mocap = m.body_mocapid[surf_body]
        # A_hat of the normal row: translational invweight0 of the two bodies (as mj_diagApprox).
        self.diag_approx = float(
            m.body_invweight0[m.geom_bodyid[self._tip], 0] + m.body_invweight0[surf_body, 0]
        )
        self._pair = 0
        self._varying = contact.time_varying or contact.exponent != 1.0
        self._last_surface, self._last_stiffness = None, None
        self._set_environment(0.0, None)

    @classmethod
    def from_setup(cls, setup, friction: float = 0.0, timestep: float = 1e-4, **options) -> MujocoPlant:
        """The plant of a :class:`~adaptive_contact.scenarios.Setup` (its true robot and contact).

        ``friction``: Coulomb coefficient; ``timestep``: MuJoCo's step (s); other keywords go to
        :class:`MujocoOptions`.
        """
        return cls(setup.robot, setup.contact, MujocoOptions(timestep=timestep, friction=friction, **options))

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints

    # --- state -----------------------------------------------------------------------------
    def reset(self, q0, qd0):
        n = self.n_joints
        return np.concatenate([np.asarray(q0, float), np.asarray(qd0, float), np.zeros(n)])

    def joint_state(self, x):
        n = self.n_joints
        return x[:n], x[n : 2 * n]

    def _load(self, x, u):
        """Write q, qd and the applied joint torque u into mjData (MuJoCo's joint order)."""
        n = self.n_joints
        d = self._data
        d.qpos[self._qadr] = x[:n]
        d.qvel[self._vadr] = x[n : 2 * n]
        d.qfrc_applied[self._vadr] = u

    def _state(self, u):
        d = self._data
        return np.concatenate([d.qpos[self._qadr], d.qvel[self._vadr], np.asarray(u, float)])

    # --- environment ------------------------------------------------------------------------
    def stiffness_now(self, t: float, q=None) -> float:
        """The stiffness (N/m) MuJoCo is set to at time t: k_s(t), or the secant k_s dx^(mu-1)."""
        k = self.contact.stiffness_at(t)
        mu = self.contact.exponent
        if mu != 1.0 and q is not None:
            dx = max(self.contact.deformation(self.robot.fk(q), t), _DX_FLOOR)
            k *= dx ** (mu - 1.0)
        return k

    def _set_environment(self, t: float, q):
        """Surface pose (mocap) and solref from contact.surface_at(t), stiffness_at(t).

        The last surface and stiffness written are remembered only to skip rewriting the same
        values; what MuJoCo sees is a function of t (and q for mu != 1) alone.
        """
        m, d = self.model, self._data
        s = self.contact.surface_at(t)
        if s is not self._last_surface:
            d.mocap_pos[self._mocap] = self._E @ s.point
            d.mocap_quat[self._mocap] = frame_quat(-(self._E @ s.normal))
            self._last_surface = s if s is self.contact.surface else None
        k = self.stiffness_now(t, q)
        if k != self._last_stiffness:
            m.pair_solref[self._pair] = solref_for(
                k, self.options.contact_damping, self.diag_approx, self.options.impedance
            )
            self._last_stiffness = k
        d.time = t

    def _environment_constant(self, t0: float, t1: float) -> bool:
        """True when surface_at and stiffness_at take one value on [t0, t1): no event starts or
        ends strictly inside and no rotation is under way. Then one MuJoCo call does all steps."""
        if self.contact.exponent != 1.0:
            return False
        for ev in self.contact.events:
            if isinstance(ev, SurfaceRotation):
                if t0 < ev.start + ev.duration and t1 > ev.start:
                    return False
            elif isinstance(ev, SurfaceShift):
                if any(t0 < b < t1 for b in (ev.start, ev.start + ev.duration)):
                    return False
            elif isinstance(ev, StiffnessChange):
                if t0 < ev.time < t1:
                    return False
            else:  # an event kind this plant does not know: step by step
                return False
        return True

    # --- Plant protocol ---------------------------------------------------------------------
    def measure(self, x, t):
        """q, qd and the magnitude (N) of MuJoCo's normal contact force on the fingertip."""
        n = self.n_joints
        q, qd = self.joint_state(x)
        self._load(x, x[2 * n :])
        self._set_environment(t, q)
        mujoco.mj_forward(self.model, self._data)
        return Measurement(t, q.copy(), qd.copy(), self.normal_force())

    def truth(self, x, t):
        """The true joint state and contact force: MuJoCo's, as ``measure`` reads them."""
        return self.measure(x, t)

    def advance(self, x, u, t, dt):
        """Hold u for dt s: round(dt / timestep) MuJoCo steps, the surface updated before each."""
        m, d = self.model, self._data
        steps = max(1, int(round(dt / self.options.timestep)))
        h = dt / steps
        m.opt.timestep = h
        u = np.asarray(u, dtype=float)
        self._load(x, u)
        if not self._varying or self._environment_constant(t, t + dt):
            self._set_environment(t, None)
            mujoco.mj_step(m, d, steps)
        else:
            for i in range(steps):
                self._set_environment(t + i * h, d.qpos[self._qadr] if self.contact.exponent != 1.0 else None)
                mujoco.mj_step(m, d)
        return self._state(u)

    # --- readings -----------------------------------------------------------------------------
    def _contact_index(self) -> int:
        """Index in mjData.contact of the fingertip-surface contact, -1 when there is none."""
        d = self._data
        if d.ncon == 0:
            return -1
        geoms = d.contact.geom
        hit = np.flatnonzero(np.any(geoms == self._tip, axis=1) & np.any(geoms == self._surf_geom, axis=1))
        return int(hit[0]) if hit.size else -1

    def contact_force(self) -> np.ndarray:
        """MuJoCo's contact force on the fingertip in its contact frame (normal, t1, t2), N,
        from the last forward pass; zeros when there is no contact."""
        i = self._contact_index()
        out = np.zeros(6)
        if i >= 0 and self._data.contact.efc_address[i] >= 0:
            mujoco.mj_contactForce(self.model, self._data, i, out)
        return out[:3]

    def normal_force(self) -> float:
        """Magnitude (N) of MuJoCo's normal contact force from the last forward pass."""
        return float(abs(self.contact_force()[0]))

    def penetration(self) -> float:
        """MuJoCo's penetration -dist (m) of the fingertip contact, 0 without contact."""
        i = self._contact_index()
        return float(-self._data.contact.dist[i]) if i >= 0 else 0.0

    def static_force(self, q, t: float = 0.0, gravity: bool = False, u=None) -> float:
        """Normal force (N) at joint positions q, zero velocity, from one mj_forward.

        With ``gravity=False`` and no torque the arm is unloaded (a_0 = 0), the quasi-static
        probe of the force-penetration curve.
        """
        m = self.model
        g = m.opt.gravity.copy()
        if not gravity:
            m.opt.gravity[:] = 0.0
        try:
            n = self.n_joints
            self._load(np.concatenate([q, np.zeros(n)]), np.zeros(n) if u is None else u)
            self._set_environment(t, np.asarray(q, float))
            mujoco.mj_forward(m, self._data)
            return self.normal_force()
        finally:
            m.opt.gravity[:] = g

    def mass_matrix(self, q) -> np.ndarray:
        """MuJoCo's joint-space inertia M(q) (mj_fullM), (n, n), in the robot model's joint order."""
        n = self.n_joints
        self._load(np.concatenate([q, np.zeros(n)]), np.zeros(n))
        mujoco.mj_forward(self.model, self._data)
        M = np.zeros((self.model.nv, self.model.nv))
        try:
            mujoco.mj_fullM(self.model, self._data, M)  # MuJoCo >= 4
        except TypeError:
            mujoco.mj_fullM(self.model, M, self._data.qM)  # MuJoCo 3
        return M[np.ix_(self._vadr, self._vadr)]

    # --- rendering ----------------------------------------------------------------------------
    @property
    def data(self) -> mujoco.MjData:
        """The internal mjData (for rendering); its content is overwritten by every call."""
        return self._data

    def set_pose(self, q, surface: FlatSurface) -> None:
        """Place the arm at joint positions q and the surface at ``surface`` (paper frame), and
        update MuJoCo's kinematics and cameras, for drawing a recorded frame."""
        n = self.n_joints
        self._load(np.concatenate([np.asarray(q, float), np.zeros(n)]), np.zeros(n))
        d = self._data
        d.mocap_pos[self._mocap] = self._E @ surface.point
        d.mocap_quat[self._mocap] = frame_quat(-(self._E @ surface.normal))
        self._last_surface = None
        mujoco.mj_forward(self.model, d)  # kinematics and camera poses

    def to_world(self, v) -> np.ndarray:
        """A paper-frame vector (d,) in MuJoCo's world frame (3,)."""
        return self._E @ np.asarray(v, dtype=float)

    def bias_force(self, q, qd) -> np.ndarray:
        """MuJoCo's C(q, qd) qd + g(q) (qfrc_bias), in the robot model's joint order."""
        self._load(np.concatenate([q, qd]), np.zeros(self.n_joints))
        mujoco.mj_forward(self.model, self._data)
        return self._data.qfrc_bias[self._vadr].copy()

    def tip_position(self, q) -> np.ndarray:
        """Fingertip centre (paper frame, m) as MuJoCo places it at joint positions q."""
        n = self.n_joints
        self._load(np.concatenate([q, np.zeros(n)]), np.zeros(n))
        mujoco.mj_kinematics(self.model, self._data)
        return np.linalg.lstsq(self._E, self._data.geom_xpos[self._tip], rcond=None)[0]


def rewrap(plant, inner):
    """``plant`` with its innermost (analytic) plant replaced by ``inner``: the scenario's sensor
    and actuator wrappers (``Sensed``, ``Saturated``, any dataclass PlantWrapper) are
    rebuilt around the MuJoCo plant, so a robustness scenario sees the same faults."""
    from dataclasses import is_dataclass, replace

    from .analytic import AnalyticPlant

    if isinstance(plant, AnalyticPlant | MujocoPlant):
        return inner
    if isinstance(plant, PlantWrapper) and is_dataclass(plant):
        return replace(plant, plant=rewrap(plant.plant, inner))
    raise ScenarioError(f"cannot put the MuJoCo plant under a {type(plant).__name__} wrapper")


def mujoco_plant_for(setup, **plant_options):
    """The setup's plant chain (sensors, actuators) around a MuJoCo plant of its robot and contact.

    ``plant_options`` go to :meth:`MujocoPlant.from_setup` (friction, timestep, ...)."""
    return rewrap(setup.plant, MujocoPlant.from_setup(setup, **plant_options))


def simulate_on_mujoco(setup, mode=None, duration: float | None = None, **plant_options):
    """Run a setup's controller, references and initial state against MuJoCo (sampled data).

    ``mode`` defaults to the setup's SampledData, else 1 kHz; ``plant_options`` go to
    :meth:`MujocoPlant.from_setup` (friction, timestep, ...). The scenario's sensor and actuator
    wrappers are kept (:func:`mujoco_plant_for`).
    """
    from ..simulation import SampledData, simulate

    if mode is None:
        mode = setup.mode if isinstance(setup.mode, SampledData) else SampledData(1000.0)
    if not isinstance(mode, SampledData):
        raise ScenarioError("the MuJoCo plant runs in sampled-data mode only; give SampledData(rate_hz)")
    plant = mujoco_plant_for(setup, **plant_options)
    return simulate(
        plant,
        setup.controller,
        setup.references,
        setup.initial,
        setup.duration if duration is None else duration,
        mode,
        meta={
            "scenario": setup.scenario.name,
            "plant": "mujoco",
            "robot": setup.scenario.robot.type,
            "friction": float(plant_options.get("friction", 0.0)),
            **effort_limit(setup.robot),
        },
    )


def make_mujoco_plant(setup, friction: float = 0.0, timestep: float = 1e-4, **options) -> MujocoPlant:
    """Shorthand for :meth:`MujocoPlant.from_setup`."""
    return MujocoPlant.from_setup(setup, friction=friction, timestep=timestep, **options)


# --- comparisons ----------------------------------------------------------------------------------
def compare_results(analytic, other) -> dict:
    """Differences between two runs of the same scenario on the same time grid (SI, degrees).

    Keys: max and RMS |f_a - f_b| (N), max |e_tan,a - e_tan,b| (m), max difference of the
    normal-estimate angle errors (deg) and of n_hat (component-wise), and final values.
    """
    from ..metrics import normal_angle_error_deg

    k = min(analytic.t.size, other.t.size)
    if not np.allclose(analytic.t[:k], other.t[:k]):
        raise ValueError("the two runs are not on the same time grid")
    df = analytic.f[:k] - other.f[:k]
    de = analytic.e_tan[:k] - other.e_tan[:k]
    ang_a = normal_angle_error_deg(analytic)[:k]
    ang_b = normal_angle_error_deg(other)[:k]
    return {
        "samples": int(k),
        "max_abs_force_diff_N": float(np.max(np.abs(df))),
        "rms_force_diff_N": float(np.sqrt(np.mean(df**2))),
        "max_abs_e_tan_diff_m": float(np.max(np.abs(de))),
        "max_normal_angle_diff_deg": float(np.max(np.abs(ang_a - ang_b))),
        "max_n_hat_diff": float(np.max(np.abs(analytic.n_hat[:k] - other.n_hat[:k]))),
        "final_normal_angle_error_deg": [float(ang_a[-1]), float(ang_b[-1])],
        "final_abs_e_tan_m": [float(abs(analytic.e_tan[k - 1])), float(abs(other.e_tan[k - 1]))],
    }


def run_both(setup, mode=None, duration: float | None = None, **plant_options) -> tuple:
    """Run a setup on the analytic plant and on MuJoCo, in the same sampled-data mode, timed.

    Returns (result_analytic, result_mujoco, report) with report = :func:`compare_results` plus
    the wall-clock and CPU (process) seconds of each run, measured back to back in this process,
    and ``cost_ratio`` = MuJoCo CPU / analytic CPU (less sensitive to a loaded machine than wall
    time). ``mode`` defaults as in :func:`simulate_on_mujoco`.
    """
    from ..simulation import SampledData, simulate

    if mode is None:
        mode = setup.mode if isinstance(setup.mode, SampledData) else SampledData(1000.0)
    duration = setup.duration if duration is None else duration
    t0, c0 = time.perf_counter(), time.process_time()
    ra = simulate(
        setup.plant,
        setup.controller,
        setup.references,
        setup.initial,
        duration,
        mode,
        meta={
            "scenario": setup.scenario.name,
            "plant": "analytic",
            "robot": setup.scenario.robot.type,
            "friction": 0.0,
            **effort_limit(setup.robot),
        },
    )
    t1, c1 = time.perf_counter(), time.process_time()
    rm = simulate_on_mujoco(setup, mode, duration, **plant_options)
    t2, c2 = time.perf_counter(), time.process_time()
    report = compare_results(ra, rm)
    opts = MujocoOptions(**plant_options)
    report.update(
        analytic_wall_s=t1 - t0,
        mujoco_wall_s=t2 - t1,
        analytic_cpu_s=c1 - c0,
        mujoco_cpu_s=c2 - c1,
        cost_ratio=(c2 - c1) / (c1 - c0),
        requested_stiffness_N_per_m=setup.contact.stiffness,
        mujoco_timestep_s=opts.timestep,
        mujoco_integrator=opts.integrator,
        friction=opts.friction,
    )
    return ra, rm, report
