"""Any serial arm described by a URDF, through Pinocchio (``pip install 'adaptive-contact[urdf]'``).

The rigid-body terms come from Pinocchio's algorithms: M(q) from ``crba`` (symmetrised), C(q, qd)
from ``computeCoriolisMatrix`` (the Christoffel form, so Mdot - 2C is skew-symmetric), g(q)
from ``computeGeneralizedGravity``. The rigid tip p(q) is a frame added at ``tip_offset`` in
the ``tip_frame``'s coordinates (the fingertip centre), J(q) its ``computeFrameJacobian`` in
LOCAL_WORLD_ALIGNED (linear rows: velocities in world axes), and Jdot(q, qd) the matrix of
``computeJointJacobiansTimeVariation`` / ``getFrameJacobianTimeVariation`` in the same frame
convention. Eq (21) needs Jdot times the reference velocity qd_r, so Jdot is a matrix here, not
the vector Jdot qd of the frame's classical acceleration.

The task position is the tip's world coordinates along ``axes`` (all three by default; a
planar arm moving in the x-y plane uses ``axes = (0, 1)``). A pose task (``orientation``, the
held orientation R_ref as URDF roll-pitch-yaw) appends three orientation coordinates, the
rotation vector phi = log(R_ref^T R) of the tip frame's orientation R relative to R_ref, so
that p = [tip; phi] (m = 6, d = 3) is a true coordinate: its Jacobian is the analytic one,
J_phi = Jr^-1(phi) R^T J_omega (Jr the right Jacobian of SO(3), J_omega the angular rows), and
Jdot its exact time derivative. An arm with more driven joints than task coordinates is
redundant (the controller's weighted pseudo-inverse resolves it) or serves a square task by
``posture``: those joints' own coordinates are appended to the task (p = [...; q_posture],
J = [...; selection rows], Jdot = [...; 0]). On orientation and posture rows the generalised
normal n = [n_s; 0] is zero, so the controller regulates them to their reference as the
paper's theory treats the non-force rows of a pose task, and the Lyapunov argument holds
unchanged.

Named URDFs: the project's own (``planar_2link``, ``arm3``) and, with the ``example-robot-data``
wheel installed, ``ur5`` and ``panda`` (:data:`BUNDLED`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import metadata, resources
from pathlib import Path

import numpy as np

from ..errors import ScenarioError, did_you_mean

_OWN = resources.files("adaptive_contact.robots") / "data"

#: URDFs by name: the project's own, and those of the example-robot-data wheel (a path under
#: its installed prefix, share/example-robot-data/robots).
BUNDLED = {
    "planar_2link": ("own", "planar_2link.urdf"),
    "arm3": ("own", "arm3.urdf"),
    "ur5": ("example-robot-data", "ur_description/urdf/ur5_robot.urdf"),
    "panda": ("example-robot-data", "panda_description/urdf/panda.urdf"),
}


_PIN = []


def _pinocchio():
    """The pinocchio module, imported on first use (a ScenarioError when it is not installed)."""
    if not _PIN:
        try:
            import pinocchio
        except ImportError:
            raise ScenarioError("URDF robots need Pinocchio: pip install 'adaptive-contact[urdf]'") from None
        _PIN.append(pinocchio)
    return _PIN[0]


def example_robot_data_root() -> Path:
    """The installed example-robot-data models (share/example-robot-data/robots), or a
    ScenarioError saying how to install them."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise ScenarioError(
            "the ur5 and panda models come with the example-robot-data wheel: "
            "pip install 'adaptive-contact[robots]'"
        ) from None
    root = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    if not root.is_dir():
        raise ScenarioError(f"example-robot-data is installed but {root} is missing; reinstall it")
    return root


def urdf_path(name_or_path: str, relative_to: Path | None = None) -> Path:
    """The file of a bundled URDF name (:data:`BUNDLED`) or of a path (relative paths taken
    from ``relative_to``, the scenario file's folder, when given)."""
    if name_or_path in BUNDLED:
        where, rel = BUNDLED[name_or_path]
        if where == "own":
            return Path(str(_OWN / rel))
        return example_robot_data_root() / rel
    p = Path(name_or_path)
    if not p.is_absolute() and relative_to is not None:
        p = relative_to / p
    if not p.is_file():
        did = did_you_mean(name_or_path, list(BUNDLED))
        raise ScenarioError(
            f"[robot] urdf {name_or_path!r} is neither a bundled model ({', '.join(BUNDLED)}) nor a file{did}"
        )
    return p


def _skew(v):
    return np.array(
        [[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]], dtype=np.result_type(v, float)
    )


def right_jacobian_inverse(phi):
    """Jr(phi)^-1 of SO(3): d/dt log(R) = Jr^-1(phi) omega_b for R = exp([phi]x) turning at the
    body rate omega_b (Pinocchio's ``Jlog3``). Written to take a complex phi, so that its
    derivative along a direction follows by the complex step."""
    K = _skew(phi)
    th2 = phi @ phi
    if abs(th2) < 1e-8:
        c = 1.0 / 12.0 + th2 / 720.0
    else:
        th = np.sqrt(th2)
        c = 1.0 / th2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))
    return np.eye(3) + 0.5 * K + c * (K @ K)


@dataclass(frozen=True, eq=False)
class UrdfRobot:
    """A serial arm from ``urdf`` (a bundled name or a path) with the rigid tip ``tip_offset``
    (m, in the ``tip_frame``'s coordinates). ``joints``: the joints the controller drives (default:
    every joint); the others are locked at ``locked`` (rad or m, default 0). ``gravity_world`` (m/s^2,
    world axes); the base placed at ``base_xyz`` (m) turned by ``base_rpy`` (rad, URDF
    roll-pitch-yaw). ``axes``: the world axes of the task position. ``orientation``: the tip
    frame's held orientation (rad, world roll-pitch-yaw) of a pose task (None: a position task).
    ``posture``: driven joints whose coordinates join the task."""

    urdf: str
    tip_frame: str
    tip_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    joints: tuple[str, ...] | None = None
    locked: tuple[tuple[str, float], ...] = ()
    gravity_world: tuple[float, float, float] = (0.0, 0.0, -9.81)
    base_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axes: tuple[int, ...] = (0, 1, 2)
    posture: tuple[str, ...] = ()
    orientation: tuple[float, float, float] | None = None
    relative_to: Path | None = None
    model: object = field(init=False, repr=False)
    data: object = field(init=False, repr=False)
    tip_id: int = field(init=False, repr=False)
    joint_names: tuple[str, ...] = field(init=False)
    posture_index: tuple[int, ...] = field(init=False, repr=False)
    effort_limit: np.ndarray = field(init=False, repr=False)
    position_limits: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False)
    R_ref: np.ndarray | None = field(init=False, repr=False)
    _rows: object = field(init=False, repr=False)
    _lower: np.ndarray = field(init=False, repr=False)
    _lwa: object = field(init=False, repr=False)

    def __post_init__(self):
        pin = _pinocchio()
        path = urdf_path(self.urdf, self.relative_to)
        try:
            full = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ScenarioError(f"[robot] urdf {str(path)!r} does not parse: {first}") from None
        names = list(full.names)[1:]
        for jname in [*(self.joints or ()), *(n for n, _ in self.locked)]:
            if jname not in names:
                did = did_you_mean(jname, names)
                raise ScenarioError(f"[robot] unknown joint {jname!r}{did}; the URDF has {', '.join(names)}")
        for jid in range(1, full.njoints):
            if full.joints[jid].nq != 1:
                raise ScenarioError(
                    f"[robot] joint {names[jid - 1]!r} has {full.joints[jid].nq} coordinates; only "
                    "revolute and prismatic joints are supported"
                )
        driven = list(self.joints) if self.joints is not None else names
        q_ref = pin.neutral(full)
        values = dict(self.locked)
        for jname in names:
            if jname not in driven:
                q_ref[full.idx_qs[full.getJointId(jname)]] = float(values.get(jname, 0.0))
        lock_ids = [full.getJointId(j) for j in names if j not in driven]
        model = pin.buildReducedModel(full, lock_ids, q_ref) if lock_ids else full
        base = pin.SE3(pin.rpy.rpyToMatrix(*self.base_rpy), np.asarray(self.base_xyz, dtype=float))
        for jid in range(1, model.njoints):
            if model.parents[jid] == 0:
                model.jointPlacements[jid] = base * model.jointPlacements[jid]
        for frame in model.frames:
            if frame.parentJoint == 0 and frame.name != "universe":
                frame.placement = base * frame.placement
        frames = [f.name for f in model.frames]
        if not model.existFrame(self.tip_frame):
            did = did_you_mean(self.tip_frame, frames)
            raise ScenarioError(f"[robot] unknown tip_frame {self.tip_frame!r}{did}")
        parent = model.frames[model.getFrameId(self.tip_frame)]
        offset = pin.SE3(np.eye(3), np.asarray(self.tip_offset, dtype=float))
        tip = pin.Frame(
            "adaptive_contact_tip",
            parent.parentJoint,
            model.getFrameId(self.tip_frame),
            parent.placement * offset,
            pin.FrameType.OP_FRAME,
        )
        tip_id = model.addFrame(tip)
        model.gravity.linear = np.asarray(self.gravity_world, dtype=float)
        axes = tuple(int(a) for a in self.axes)
        if not axes or len(set(axes)) != len(axes) or not set(axes) <= {0, 1, 2}:
            raise ScenarioError(f"[robot] axes must be distinct world axes among 0, 1, 2, got {list(axes)}")
        set_ = object.__setattr__
        if self.orientation is not None and axes != (0, 1, 2):
            raise ScenarioError(
                "[robot] a pose task (orientation_rpy_deg) needs the 3-D position: plane = 'xyz'"
            )
        set_(self, "R_ref", None if self.orientation is None else pin.rpy.rpyToMatrix(*self.orientation))
        set_(self, "axes", axes)
        set_(self, "_rows", list(axes) if axes != (0, 1, 2) else slice(0, 3))
        set_(self, "_lower", np.tril(np.ones((model.nv, model.nv), dtype=bool), -1))
        set_(self, "_lwa", pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        set_(self, "model", model)
        set_(self, "data", model.createData())
        set_(self, "tip_id", tip_id)
        set_(self, "joint_names", tuple(model.names[1:]))
        for jname in self.posture:
            if jname not in self.joint_names:
                did = did_you_mean(jname, list(self.joint_names))
                raise ScenarioError(f"[robot] posture joint {jname!r} is not a driven joint{did}")
        set_(self, "posture_index", tuple(self.joint_names.index(j) for j in self.posture))
        set_(self, "effort_limit", np.array(model.effortLimit, dtype=float))
        set_(
            self, "position_limits", (np.array(model.lowerPositionLimit), np.array(model.upperPositionLimit))
        )

    # ---------------------------------------------------------------------------- dimensions

    @property
    def n_joints(self) -> int:
        return int(self.model.nv)

    @property
    def pose(self) -> bool:
        return self.R_ref is not None

    @property
    def task_dim(self) -> int:
        return len(self.axes) + (3 if self.pose else 0) + len(self.posture_index)

    @property
    def position_dim(self) -> int:
        return len(self.axes)

    # ------------------------------------------------------------------------------- terms

    def terms(self, q, qd):
        """(M, C, g, p, J, Jdot) at (q, qd), as C-ordered arrays."""
        pin = _pinocchio()
        model, data = self.model, self.data
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        M = self.mass_matrix(q)
        C = np.ascontiguousarray(pin.computeCoriolisMatrix(model, data, q, qd))
        g = np.array(pin.computeGeneralizedGravity(model, data, q))
        pin.computeJointJacobiansTimeVariation(model, data, q, qd)  # the joint Jacobians too
        pin.updateFramePlacements(model, data)
        J6 = pin.getFrameJacobian(model, data, self.tip_id, self._lwa)
        dJ6 = pin.getFrameJacobianTimeVariation(model, data, self.tip_id, self._lwa)
        p, J, Jdot = self._task_rows(q, qd, J6, dJ6)
        return M, C, g, p, J, Jdot

    def _task_rows(self, q, qd, J6=None, dJ6=None):
        """(p, J, Jdot) of the task from the tip frame's placement (``data.oMf``, updated), its
        6 x n Jacobian J6 (LOCAL_WORLD_ALIGNED; None: J and Jdot None) and time variation dJ6
        (None: Jdot None): the position rows, the orientation rows of a pose task, the posture
        rows."""
        rows = self._rows
        tip = self.data.oMf[self.tip_id]
        p = np.array(tip.translation[rows])
        J = None if J6 is None else np.ascontiguousarray(J6[rows])
        Jdot = None if dJ6 is None else np.ascontiguousarray(dJ6[rows])
        if not (self.pose or self.posture_index):
            return p, J, Jdot
        parts = ([p], None if J is None else [J], None if Jdot is None else [Jdot])
        if self.pose:
            Jw = None if J6 is None else J6[3:]
            dJw = None if dJ6 is None else dJ6[3:]
            for part, row in zip(
                parts, self._orientation_rows(np.array(tip.rotation), Jw, qd, dJw), strict=True
            ):
                if part is not None:
                    part.append(row)
        if self.posture_index:
            idx = list(self.posture_index)
            sel = np.eye(self.n_joints)[idx]
            for part, row in zip(
                parts, (np.asarray(q, dtype=float)[idx], sel, np.zeros_like(sel)), strict=True
            ):
                if part is not None:
                    part.append(row)
        p, J, Jdot = parts
        return (
            np.concatenate(p),
            None if J is None else np.vstack(J),
            None if Jdot is None else np.vstack(Jdot),
        )

    def _orientation_rows(self, R, Jw, qd, dJw):
        """phi = log(R_ref^T R), J_phi = Jr^-1(phi) R^T Jw (None without Jw) and its time
        derivative (None without dJw). Jw, dJw: the world angular rows of the Jacobian and
        their derivative."""
        pin = _pinocchio()
        phi = np.array(pin.log3(self.R_ref.T @ R))
        if Jw is None:
            return phi, None, None
        Jb = R.T @ Jw  # body angular rows: omega_b = Jb qd
        A = right_jacobian_inverse(phi)
        Jo = A @ Jb
        if dJw is None:
            return phi, Jo, None
        omega_b = Jb @ np.asarray(qd, dtype=float)
        dJb = -_skew(omega_b) @ Jb + R.T @ dJw  # d/dt (R^T Jw), with dR/dt = R [omega_b]x
        h = 1e-30  # complex step: dA/dt = Im A(phi + i h phi_dot) / h, exact to rounding
        A_dot = right_jacobian_inverse(phi + 1j * h * (A @ omega_b)).imag / h
        return phi, Jo, A_dot @ Jb + A @ dJb

    def mass_matrix(self, q):
        """M(q) from ``crba``, whose upper triangle is mirrored."""
        pin = _pinocchio()
        upper = pin.crba(self.model, self.data, np.asarray(q, dtype=float))
        M = np.array(upper, order="C")
        np.copyto(M, upper.T, where=self._lower)
        return M

    def coriolis(self, q, qd):
        pin = _pinocchio()
        return np.array(
            pin.computeCoriolisMatrix(self.model, self.data, np.asarray(q, float), np.asarray(qd, float))
        )

    def gravity(self, q):
        pin = _pinocchio()
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, dtype=float)))

    def tip_position(self, q):
        """The rigid tip's task-axis coordinates (m), without posture rows."""
        pin = _pinocchio()
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return np.array(self.data.oMf[self.tip_id].translation[self._rows])

    def tip_point_jacobian(self, q):
        """(p, J): the rigid tip's task-axis position (m) and its linear Jacobian, without the
        orientation and posture rows: what the contact force needs, in one Pinocchio pass."""
        pin = _pinocchio()
        J6 = pin.computeFrameJacobian(
            self.model, self.data, np.asarray(q, dtype=float), self.tip_id, self._lwa
        )
        rows = self._rows
        return np.array(self.data.oMf[self.tip_id].translation[rows]), np.ascontiguousarray(J6[rows])

    def fk(self, q):
        pin = _pinocchio()
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self._task_rows(q, None)[0]

    def jacobian(self, q):
        pin = _pinocchio()
        q = np.asarray(q, dtype=float)
        # computeFrameJacobian also places the tip frame (data.oMf), which the pose rows read
        J6 = pin.computeFrameJacobian(self.model, self.data, q, self.tip_id, self._lwa)
        return self._task_rows(q, None, J6)[1]

    def jacobian_dot(self, q, qd):
        return self.terms(q, qd)[5]

    def jdot_qdot(self, q, qd):
        return self.jacobian_dot(q, qd) @ np.asarray(qd, dtype=float)

    def classical_acceleration(self, q, qd):
        """The tip's classical acceleration at zero joint acceleration, from Pinocchio's frame
        acceleration (equal to Jdot qd: a check of :meth:`jacobian_dot`)."""
        if self.pose:
            raise ValueError("classical_acceleration checks position tasks only")
        pin = _pinocchio()
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        pin.forwardKinematics(self.model, self.data, q, qd, np.zeros_like(qd))
        pin.updateFramePlacements(self.model, self.data)
        a = np.array(pin.getFrameClassicalAcceleration(self.model, self.data, self.tip_id, self._lwa).linear)
        return np.concatenate([a[list(self.axes)], np.zeros(len(self.posture_index))])

    def forward_dynamics(self, q, qd, tau):
        """qdd = M^-1 (tau - C qd - g), by Pinocchio's ``aba``."""
        pin = _pinocchio()
        return np.array(pin.aba(self.model, self.data, np.asarray(q, float), np.asarray(qd, float), tau))

    def kinetic_energy(self, q, qd):
        qd = np.asarray(qd, dtype=float)
        return 0.5 * qd @ self.mass_matrix(q) @ qd

    def inverse_kinematics(self, p_t, seed=None, tol: float = 1e-10, iterations: int = 200) -> np.ndarray:
        """Joint values placing the rigid tip at ``p_t`` (m, task axes), and for a pose task
        turning the tip frame to the held orientation, by damped least squares from ``seed``
        (default: mid-range of the joint limits where they are finite, else 0); a redundant
        arm's self-motion keeps it near the seed.

        Raises ScenarioError when no iterate comes within 1e-6 m (the point is out of reach)."""
        target = np.asarray(p_t, dtype=float)[: self.position_dim]
        if seed is None or isinstance(seed, str):
            lo, hi = self.position_limits
            finite = np.isfinite(lo) & np.isfinite(hi) & (hi - lo < 1e3)
            seed = np.where(finite, 0.5 * (lo + hi), 0.0)
        q = np.array(seed, dtype=float)
        q_seed = q.copy()
        k = self.position_dim + (3 if self.pose else 0)  # position and orientation rows

        def error(q):
            p = self.fk(q)[:k]
            return np.concatenate([target - p[: self.position_dim], -p[self.position_dim : k]])

        err = error(q)
        for _ in range(iterations):
            if np.linalg.norm(err) < tol:
                break
            J = self.jacobian(q)[:k]
            lam = 1e-6 + 1e-2 * min(1.0, float(np.linalg.norm(err)))
            J_pinv = J.T @ np.linalg.inv(J @ J.T + lam**2 * np.eye(k))
            # a redundant arm's null-space motion stays near the seed
            step = J_pinv @ err + 0.5 * (q_seed - q - J_pinv @ (J @ (q_seed - q)))
            q = q + step * min(1.0, 0.5 / max(float(np.max(np.abs(step))), 1e-300))
            err = error(q)
        revolute = np.array([j.shortname().startswith("JointModelR") for j in self.model.joints[1:]])
        q = np.where(revolute, (q + np.pi) % (2 * np.pi) - np.pi, q)
        if np.linalg.norm(err) > 1e-6:
            what = "rigid-tip point" if not self.pose else "rigid-tip pose (point and orientation_rpy_deg)"
            raise ScenarioError(
                f"{what} {np.round(target, 5).tolist()} is out of reach of the {self.urdf} "
                f"arm (closest {np.linalg.norm(err) * 1e3:.2f} mm or mrad away); move the contact "
                "point or the surface, or give [initial] joints"
            )
        lo, hi = self.position_limits
        outside = [self.joint_names[i] for i in np.flatnonzero((q < lo - 1e-9) | (q > hi + 1e-9))]
        if outside:
            raise ScenarioError(
                f"the pose that places the rigid tip at {np.round(target, 5).tolist()} puts "
                f"{', '.join(outside)} outside the URDF's joint limits; give [initial] joints"
            )
        return q
