"""A picture of the motion: the arm, the true and the estimated surface, the force, f vs f_d.

:func:`animate` reads a :class:`~adaptive_contact.result.SimulationResult` (t, q, p, f, f_d,
n_hat, theta_hat, n_s, theta) and the robot model (to draw the links) and writes a GIF (pillow)
or an MP4 (imageio-ffmpeg). Two renderers draw the upper panel:

* ``"matplotlib"`` works everywhere: links as lines, the fingertip as a circle of radius r, the
  true surface {x : n_s^T x = theta_1} with its material shaded, the estimated surface dashed,
  the contact force as an arrow and a 5 cm scale bar, with a legend.
* ``"mujoco"`` renders the generated MJCF offscreen with ``mujoco.Renderer`` (needs an OpenGL
  context: MUJOCO_GL=egl or osmesa) and draws the estimated surface, the force arrow and a 5 cm
  scale bar as extra scene geoms; matplotlib lays a legend over the image.

The estimated surface is the plane the controller's estimate implies (:func:`estimated_surface`):
normal n_hat / |n_hat|, through the tip's nearest point p + (theta1_hat - n_hat^T p) n_hat / |n_hat|
(eq 6: the controller's deformation estimate is r - theta1_hat + n_hat^T p). It is an estimate
with no confidence bound: theta1_hat is identified only when the motion excites it (on the paper
run it ends some 30 mm inside the true surface), so the heading gives its offset from the true
surface at the tip. The force arrow is the contact force on the fingertip, f along -n_s, drawn
from inside the surface material with its head at the contact point, so that the fingertip does
not hide it; its length is f * FORCE_SCALE. Each frame's heading names the run
(:func:`adaptive_contact.plots.run_title`: scenario, plant, rate, friction where recorded).

``renderer="auto"`` tries MuJoCo and falls back to matplotlib, saying why. Frames are taken at
``fps`` frames per second of video with ``speed`` simulated seconds per video second, so a
10 s run at the defaults (20 fps, speed 1) has 201 frames.

:func:`overlay_figure` sets an analytic-plant run beside a MuJoCo-plant run of the same scenario.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .geometry import angle_between_deg  # noqa: E402
from .result import SimulationResult  # noqa: E402

RENDERERS = ("auto", "matplotlib", "mujoco")
# Force arrow length per newton (m/N) and the half-length (m) of the drawn surface segments.
FORCE_SCALE = 0.006
SURFACE_HALF_LENGTH = 0.22
# Length (m) of the scale bar drawn in the scene.
SCALE_BAR = 0.05
# Output frame size in pixels (multiples of 16 so that H.264 needs no resizing), and the rows of
# the heading band (two lines: the run, then the frame's values) and of the scene band above the
# f vs f_d panel.
FRAME_SIZE = (640, 720)
HEADING_ROWS = 44
SCENE_ROWS = 480
# MuJoCo planar scenes: overlays sit this far (m) in front of the plane of motion, towards the
# orthographic camera, ahead of the surface block (0.15 m half-depth) and of the arm.
OVERLAY_FRONT = 0.2
# MuJoCo draws an mjGEOM_ARROW of size[2] = L only L / 2 long from its tail (measured with
# mujoco 4.0.1, orthographic camera): the force arrow's size[2] is stretched by this factor so
# that its head reaches the contact point.
MUJOCO_ARROW_STRETCH = 2.0
# Labels shared by the renderers' legends.
LABEL_TRUE = "true surface (material shaded)"
LABEL_EST = r"estimated surface ($\hat n$, $\hat\theta_1$): estimate, no confidence bound"
LABEL_FORCE = f"contact force on fingertip (1 N = {1e3 * FORCE_SCALE:g} mm)"


class RendererUnavailable(RuntimeError):
    """MuJoCo's offscreen renderer could not get an OpenGL context."""


class VideoWriterUnavailable(RuntimeError):
    """The requested video format needs a package that is not installed."""


# --- geometry read from the result ------------------------------------------------------------
def link_points(robot, q) -> np.ndarray:
    """(k, d) polyline of the robot at joint positions q, base frame (m).

    Planar arm: base, elbow = base + l1 [cos q1, sin q1], tip = fk(q). Cartesian robot: the tip
    at q = 0 (``offset``), then each axis' displacement in turn, ending at the tip.
    """
    q = np.asarray(q, dtype=float)
    if hasattr(robot, "link_lengths"):
        base = np.asarray(robot.base, dtype=float)
        l1 = float(robot.params[0])
        elbow = base + l1 * np.array([np.cos(q[0]), np.sin(q[0])])
        return np.array([base, elbow, robot.fk(q)[:2]])
    n = robot.n_joints
    pts = [np.asarray(robot.fk(np.zeros(n)), dtype=float)[:n]]
    for i in range(n):
        step = np.zeros(n)
        step[i] = q[i]
        pts.append(pts[-1] + step)
    return np.array(pts)


def fingertip_radius(result: SimulationResult) -> float:
    """The fingertip radius r (m) implied by a run with a linear force law at t = 0:
    r = dx + n_s^T (p_s - p) with dx = theta_0 f, n_s^T p_s = theta_1 (eq 2). Pass the radius
    to :func:`animate` when the contact law is not linear."""
    ns, p = result.n_s[0], result.p[0, : result.position_dim]
    return float(result.theta[0, 0] * result.f[0] + result.theta[0, 1] - ns @ p)


def estimated_surface(result: SimulationResult, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(unit normal, point) of the surface the controller's estimate implies at sample k.

    The controller's deformation estimate is dx_hat = r - theta1_hat + n_hat^T p (eq 6) with
    n_hat not necessarily unit; its surface is then at distance theta1_hat - n_hat^T p from the tip
    centre p along n_hat / |n_hat|. The point returned is the one nearest p."""
    d = result.position_dim
    nh = np.asarray(result.n_hat[k], dtype=float)
    n = nh / np.linalg.norm(nh)
    p = np.asarray(result.p[k, :d], dtype=float)
    return n, p + (result.theta_hat[k, 1] - nh @ p) * n


def estimate_offset(result: SimulationResult, k: int) -> float:
    """How far (m) the estimated surface lies beyond the true one at the tip, along n_s (positive:
    inside the material): n_s^T (estimated point - true point), both nearest the tip centre."""
    d = result.position_dim
    ns = result.n_s[k] / np.linalg.norm(result.n_s[k])
    p = result.p[k, :d]
    true_point = _nearest_on_plane(ns, result.theta[k, 1] / np.linalg.norm(result.n_s[k]), p)
    return float(ns @ (estimated_surface(result, k)[1] - true_point))


def force_arrow(result: SimulationResult, k: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(tail, head) of the contact-force arrow: the force on the fingertip, f along -n_s, with its
    head at the contact point p + r n_s and its tail f * FORCE_SCALE inside the surface."""
    d = result.position_dim
    ns = result.n_s[k] / np.linalg.norm(result.n_s[k])
    head = result.p[k, :d] + radius * ns
    return head + FORCE_SCALE * max(float(result.f[k]), 0.0) * ns, head


def _nearest_on_plane(normal, offset, x) -> np.ndarray:
    """Point of {y : normal^T y = offset} nearest to x (normal need not be unit)."""
    return x - (normal @ x - offset) * normal / (normal @ normal)


def _segment(normal, offset, centre, half) -> np.ndarray:
    """(2, 2) end points of the planar line {n^T y = offset}, centred near ``centre``."""
    n = np.asarray(normal, dtype=float)
    c = _nearest_on_plane(n, offset, centre)
    o = np.array([-n[1], n[0]]) / np.linalg.norm(n)
    return np.array([c - half * o, c + half * o])


def _plane_patch(normal, offset, centre, half) -> np.ndarray:
    """(4, 3) corners of a square of the plane {n^T y = offset} centred near ``centre``."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    c = _nearest_on_plane(np.asarray(normal, float), offset, centre)
    a = np.eye(3)[np.argmin(np.abs(n))]
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return np.array([c + half * (su * u + sv * v) for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def frame_indices(t: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """Sample indices of the frames: one every speed / fps simulated seconds, from t[0] to t[-1]."""
    if not fps > 0 or not speed > 0:
        raise ValueError(f"fps and speed must be > 0, got fps = {fps}, speed = {speed}")
    step = speed / fps
    times = t[0] + step * np.arange(int(np.floor((t[-1] - t[0]) / step + 1e-9)) + 1)
    idx = np.searchsorted(t, times - 1e-12)
    return np.minimum(idx, t.size - 1)


# --- the lower panel: f vs f_d with a cursor ------------------------------------------------------
def _force_panel(ax, r: SimulationResult):
    """f and f_d over the whole run; returns the moving cursor line and marker."""
    ax.plot(r.t, r.f_d, "--", color="C1", lw=1.2, label=r"$f_d$")
    ax.plot(r.t, r.f, color="C0", lw=1.2, label=r"$f$")
    ax.set_xlim(r.t[0], r.t[-1])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("force (N)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    cursor = ax.axvline(r.t[0], color="0.3", lw=0.8)
    (dot,) = ax.plot([r.t[0]], [r.f[0]], "o", color="C0", ms=4)
    return cursor, dot


# --- matplotlib scene ---------------------------------------------------------------------------
class _MatplotlibPlanar:
    """Upper panel for 2-D robots: arm, fingertip, true and estimated line, force arrow."""

    blit = True

    def __init__(self, ax, r: SimulationResult, robot, radius: float):
        from matplotlib.patches import FancyArrowPatch
        from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

        self.r, self.robot, self.radius = r, robot, radius
        self.trace_step = max(1, r.t.size // 500)
        every = max(1, r.t.size // 50)
        pts = np.concatenate([link_points(robot, q) for q in r.q[::every]])
        tails = np.array([force_arrow(r, k, radius)[0] for k in range(0, r.t.size, every)])
        pts = np.concatenate([pts, tails])
        lo = pts.min(axis=0) - 0.08
        hi = pts.max(axis=0) + 0.08
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(True, alpha=0.2)
        self.material = ax.fill([0], [0], color="0.75", alpha=0.6, lw=0)[0]
        (self.true_line,) = ax.plot([], [], color="0.25", lw=2.0, label=LABEL_TRUE)
        (self.est_line,) = ax.plot([], [], "--", color="C2", lw=1.6, label=LABEL_EST)
        (self.trace,) = ax.plot([], [], color="C0", lw=0.6, alpha=0.5, label="tip path")
        (self.arm,) = ax.plot([], [], "-o", color="C1", lw=4, ms=6, solid_capstyle="round")
        self.tip = plt.Circle((0, 0), radius, color="0.2", alpha=0.6)
        ax.add_patch(self.tip)
        self.arrow = FancyArrowPatch(
            (0, 0), (0, 0), arrowstyle="-|>", mutation_scale=14, color="C3", lw=2, zorder=5
        )
        ax.add_patch(self.arrow)
        (force_key,) = ax.plot([], [], color="C3", lw=2, label=LABEL_FORCE)
        ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
        bar = AnchoredSizeBar(
            ax.transData,
            SCALE_BAR,
            f"{1e2 * SCALE_BAR:g} cm",
            "lower right",
            pad=0.4,
            frameon=False,
            size_vertical=0.002,
        )
        ax.add_artist(bar)
        self.artists = [
            self.material,
            self.true_line,
            self.est_line,
            self.trace,
            self.arm,
            self.tip,
            self.arrow,
        ]

    def draw(self, k: int):
        r = self.r
        p = r.p[k, :2]
        ns, th1 = r.n_s[k], r.theta[k, 1]
        seg = _segment(ns, th1, p, SURFACE_HALF_LENGTH)
        depth = 0.06 * ns / np.linalg.norm(ns)
        self.material.set_xy(np.array([seg[0], seg[1], seg[1] + depth, seg[0] + depth]))
        self.true_line.set_data(seg[:, 0], seg[:, 1])
        n_est, x_est = estimated_surface(r, k)
        est = _segment(n_est, n_est @ x_est, p, SURFACE_HALF_LENGTH)
        self.est_line.set_data(est[:, 0], est[:, 1])
        trace = r.p[: k + 1 : self.trace_step]
        self.trace.set_data(trace[:, 0], trace[:, 1])
        pts = link_points(self.robot, r.q[k])
        self.arm.set_data(pts[:, 0], pts[:, 1])
        self.tip.center = (p[0], p[1])
        tail, head = force_arrow(r, k, self.radius)
        self.arrow.set_positions(tuple(tail), tuple(head))


class _MatplotlibSpatial:
    """Upper panel for 3-D robots: gantry polyline, tip, true and estimated plane patches, force.

    The view angle is fixed, so the axes are drawn once and the moving artists are projected
    (``do_3d_projection``) and blitted on top."""

    blit = True

    def __init__(self, ax, r: SimulationResult, robot, radius: float):
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        self.r, self.robot, self.radius, self.ax = r, robot, radius, ax
        pts = np.concatenate([link_points(robot, q) for q in r.q[:: max(1, r.t.size // 50)]])
        lo, hi = pts.min(axis=0) - 0.1, pts.max(axis=0) + 0.1
        half = 0.5 * float(np.max(hi - lo))
        mid = 0.5 * (lo + hi)
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(mid[2] - half, mid[2] + half)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        self.true_plane = Poly3DCollection([np.zeros((4, 3))], color="0.6", alpha=0.45, label=LABEL_TRUE)
        self.est_plane = Poly3DCollection(
            [np.zeros((4, 3))], facecolor="C2", alpha=0.25, edgecolor="C2", label=LABEL_EST
        )
        ax.add_collection3d(self.true_plane)
        ax.add_collection3d(self.est_plane)
        (self.arm,) = ax.plot([], [], [], "-o", color="C1", lw=3, ms=4)
        (self.trace,) = ax.plot([], [], [], color="C0", lw=0.6, alpha=0.6, label="tip path")
        (self.force,) = ax.plot([], [], [], color="C3", lw=2.5, label=LABEL_FORCE)
        (self.head,) = ax.plot([], [], [], "o", color="C3", ms=4)
        ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
        self.artists = [self.true_plane, self.est_plane, self.arm, self.trace, self.force, self.head]

    def draw(self, k: int):
        r = self.r
        p = r.p[k, :3]
        self.true_plane.set_verts([_plane_patch(r.n_s[k], r.theta[k, 1], p, SURFACE_HALF_LENGTH)])
        n_est, x_est = estimated_surface(r, k)
        self.est_plane.set_verts([_plane_patch(n_est, n_est @ x_est, p, SURFACE_HALF_LENGTH)])
        pts = link_points(self.robot, r.q[k])
        self.arm.set_data_3d(pts[:, 0], pts[:, 1], pts[:, 2])
        trace = r.p[: k + 1 : max(1, r.t.size // 500)]
        self.trace.set_data_3d(trace[:, 0], trace[:, 1], trace[:, 2])
        seg = np.array(force_arrow(r, k, self.radius))
        self.force.set_data_3d(seg[:, 0], seg[:, 1], seg[:, 2])
        self.head.set_data_3d(seg[1:, 0], seg[1:, 1], seg[1:, 2])
        for poly in (self.true_plane, self.est_plane):
            poly.do_3d_projection()


# --- MuJoCo scene -------------------------------------------------------------------------------
class _MujocoView:
    """Upper panel drawn by MuJoCo's offscreen renderer, shown as an image in the scene band with
    a matplotlib legend laid over it. Overlays (estimated surface, force arrow, 5 cm scale bar) are
    extra scene geoms. The surface block is made translucent in this drawing-only model so that
    what lies inside the material (the force arrow's tail, an estimate inside the surface) shows."""

    blit = True

    def __init__(self, r: SimulationResult, robot, radius: float, size: tuple[int, int]):
        from .contact import ContactModel, FlatSurface
        from .plants import mujoco_plant  # sets the headless OpenGL default before mujoco loads
        from .plants.mujoco_plant import MujocoPlant

        self.mujoco = mujoco = mujoco_plant.mujoco
        self.r = r
        # The surface point nearest the initial tip: the generated camera frames it.
        surf = FlatSurface(r.n_s[0], _nearest_on_plane(r.n_s[0], r.theta[0, 1], r.p[0, : r.position_dim]))
        contact = ContactModel(surf, radius, 1.0)  # the stiffness plays no part in a picture
        self.plant = MujocoPlant(robot, contact)
        model = self.plant.model
        solid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "surface_solid")
        if solid >= 0:
            model.geom_rgba[solid, 3] = 0.55
        self.radius = radius
        width, height = size
        self.renderer = open_mujoco_renderer(model, height, width)
        self.camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "side")
        self.pixels = np.zeros((height, width, 3), dtype=np.uint8)
        self.artists = []

    def attach(self, ax) -> None:
        """Show the rendered image in ``ax`` (the scene band) with the legend over it."""
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        ax.set_axis_off()
        self.image = ax.imshow(self.pixels, interpolation="nearest", aspect="auto")
        handles = [
            Patch(color=(0.42, 0.48, 0.6), alpha=0.7, label=LABEL_TRUE),
            Patch(color=(0.1, 0.65, 0.2), label=LABEL_EST),
            Line2D([], [], color=(0.85, 0.15, 0.1), lw=2.5, label=LABEL_FORCE),
            Line2D([], [], color="0.05", lw=3, label=f"scale bar: {1e2 * SCALE_BAR:g} cm"),
        ]
        legend = ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.85)
        self.artists = [self.image, legend]

    def _add_geom(self, kind, size, pos, mat, rgba):
        scene = self.renderer.scene
        if scene.ngeom >= scene.maxgeom:
            return None
        g = scene.geoms[scene.ngeom]
        self.mujoco.mjv_initGeom(
            g,
            kind,
            np.asarray(size, float),
            np.asarray(pos, float),
            np.asarray(mat, float).ravel(),
            np.asarray(rgba, np.float32),
        )
        scene.ngeom += 1
        return g

    def _scale_bar(self, surface_point: np.ndarray, surface_normal: np.ndarray) -> None:
        """A SCALE_BAR long black bar with end ticks: in the lower left corner of an orthographic
        (planar) view, in front of everything; on the surface beside the contact in a 3-D view."""
        mj, model = self.mujoco, self.plant.model
        cam = self.camera
        half = 0.5 * SCALE_BAR
        if model.cam_projection[cam] == mj.mjtProjection.mjPROJ_ORTHOGRAPHIC:
            h_ext = float(model.cam_fovy[cam])
            w_ext = h_ext * self.pixels.shape[1] / self.pixels.shape[0]
            c = self.plant.data.cam_xpos[cam]
            centre = np.array([c[0] - 0.5 * w_ext + 0.05 + half, -OVERLAY_FRONT, c[2] - 0.5 * h_ext + 0.05])
            along, across = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
        else:
            n = surface_normal / np.linalg.norm(surface_normal)
            a = np.eye(3)[np.argmin(np.abs(n))]
            along = np.cross(n, a)
            along /= np.linalg.norm(along)
            across = np.cross(n, along)
            centre = surface_point + 0.14 * across - 0.002 * n
        for end, length in ((0.0, half), (-half, 0.006), (half, 0.006)):
            x = along if length == half else across
            y = across if length == half else along
            mat = np.column_stack([x, y, np.cross(x, y)])
            self._add_geom(
                mj.mjtGeom.mjGEOM_BOX,
                [length, 0.0015, 0.0015],
                centre + end * along,
                mat,
                [0.02, 0.02, 0.02, 1],
            )

    def draw(self, k: int):
        from .contact import FlatSurface
        from .plants.mujoco_plant import frame_quat

        mj, r, plant = self.mujoco, self.r, self.plant
        d = r.position_dim
        p = r.p[k, :d]
        ns = r.n_s[k] / np.linalg.norm(r.n_s[k])
        true_point = _nearest_on_plane(ns, r.theta[k, 1], p)
        plant.set_pose(r.q[k], FlatSurface(ns, true_point))
        self.renderer.update_scene(plant.data, camera=self.camera)
        flags = self.renderer.scene.flags
        flags[mj.mjtRndFlag.mjRND_SHADOW] = 0  # shadows and reflections cost 3x in software GL
        flags[mj.mjtRndFlag.mjRND_REFLECTION] = 0
        # Estimated surface: a thin slab whose upper face is the plane of estimated_surface.
        # Planar runs: overlays sit in front of the surface block and the arm (towards the
        # orthographic camera, -Y).
        front = np.array([0.0, -OVERLAY_FRONT, 0.0]) if d == 2 else np.zeros(3)
        n_est, x_est = estimated_surface(r, k)
        centre = plant.to_world(x_est) + front
        quat = frame_quat(-plant.to_world(n_est))
        mat = np.zeros(9)
        mj.mju_quat2Mat(mat, quat)
        self._add_geom(
            mj.mjtGeom.mjGEOM_BOX,
            [SURFACE_HALF_LENGTH, 0.16 if d == 3 else 0.001, 0.0015],
            centre,
            mat,
            [0.1, 0.65, 0.2, 0.8 if d == 2 else 0.45],
        )
        # Force on the fingertip: from inside the material to the contact point, length f * FORCE_SCALE.
        tail, head = force_arrow(r, k, self.radius)
        g = self._add_geom(
            mj.mjtGeom.mjGEOM_ARROW, [0.0, 0.0, 0.0], [0, 0, 0], np.eye(3), [0.85, 0.15, 0.1, 1.0]
        )
        if g is not None and r.f[k] > 0:
            mj.mjv_connector(
                g, mj.mjtGeom.mjGEOM_ARROW, 0.005, plant.to_world(tail) + front, plant.to_world(head) + front
            )
            g.size[2] *= MUJOCO_ARROW_STRETCH
        self._scale_bar(plant.to_world(true_point), plant.to_world(ns))
        self.pixels = self.renderer.render()
        if self.artists:
            self.image.set_data(self.pixels)

    def close(self):
        self.renderer.close()


_RENDERER_FAILURE: list[str] = []  # MuJoCo aborts on a second GL context attempt after a failure


def open_mujoco_renderer(model, height: int, width: int):
    """``mujoco.Renderer(model, height, width)``, or :class:`RendererUnavailable` saying what is
    missing. MuJoCo picks its OpenGL backend from MUJOCO_GL when it is first imported
    (:mod:`adaptive_contact.plants.mujoco_plant` defaults it to ``egl`` on a headless Linux).

    A failed attempt is remembered: MuJoCo aborts the process when asked for a second context
    after a failed one, so later calls raise the first failure's message without trying."""
    import os

    from .plants.mujoco_plant import mujoco

    backend = os.environ.get("MUJOCO_GL", "") or "unset"
    cls = getattr(mujoco, "GLContext", None)
    kind = getattr(cls, "__module__", "none")
    hint = (
        "Headless rendering needs EGL (libEGL, e.g. apt install libegl1) with MUJOCO_GL=egl, or "
        "OSMesa (libOSMesa, apt install libosmesa6) with MUJOCO_GL=osmesa, set before mujoco is "
        "first imported; or use renderer='matplotlib'."
    )
    if _RENDERER_FAILURE:
        raise RendererUnavailable(_RENDERER_FAILURE[0])
    headless = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if kind.endswith("glfw") and headless:
        msg = (
            f"MuJoCo's OpenGL backend is GLFW (MUJOCO_GL={backend}), which needs a display, and "
            f"there is none (DISPLAY is not set). {hint}"
        )
        _RENDERER_FAILURE.append(msg)
        raise RendererUnavailable(msg)
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as exc:  # any failure to get a GL context: ImportError, RuntimeError, FatalError
        msg = (
            f"MuJoCo's offscreen renderer could not get an OpenGL context (MUJOCO_GL={backend}, "
            f"backend {kind}): {type(exc).__name__}: {exc}. {hint}"
        )
        _RENDERER_FAILURE.append(msg)
        raise RendererUnavailable(msg) from exc


# --- writers --------------------------------------------------------------------------------------
class _GifWriter:
    def __init__(self, path: Path, fps: float):
        self.path, self.fps, self.frames = path, fps, []

    def add(self, rgb: np.ndarray):
        from PIL import Image

        self.frames.append(Image.fromarray(rgb).quantize(colors=255, method=Image.Quantize.FASTOCTREE))

    def close(self):
        if not self.frames:
            raise ValueError("no frames to write")
        from .outdir import replacing

        with replacing(self.path) as tmp:
            self.frames[0].save(
                tmp,
                save_all=True,
                append_images=self.frames[1:],
                duration=int(round(1000.0 / self.fps)),
                loop=0,
                disposal=1,
            )


class _Mp4Writer:
    def __init__(self, path: Path, fps: float):
        try:
            import imageio.v2 as imageio
            import imageio_ffmpeg  # noqa: F401
        except ImportError as exc:
            raise VideoWriterUnavailable(
                f"writing {path.name} needs imageio with the ffmpeg plugin ({exc.name} is missing): "
                "pip install imageio imageio-ffmpeg, or write a .gif instead"
            ) from None
        self.writer = imageio.get_writer(
            path, fps=fps, codec="libx264", quality=7, macro_block_size=16, pixelformat="yuv420p"
        )

    def add(self, rgb: np.ndarray):
        self.writer.append_data(rgb)

    def close(self):
        self.writer.close()


def _writer(path: Path, fps: float):
    suffix = path.suffix.lower()
    if suffix == ".gif":
        return _GifWriter(path, fps)
    if suffix == ".mp4":
        return _Mp4Writer(path, fps)
    raise ValueError(f"animation file must end in .gif or .mp4, got {path.name!r}")


def animation_title(result: SimulationResult, title: str | None = None, mujoco: bool = False) -> str:
    """The heading's first line: ``title``, by default :func:`adaptive_contact.plots.run_title`
    (scenario, plant, rate, friction where recorded), with " · drawn by MuJoCo" for that renderer
    (the plant that produced the run is named separately: a MuJoCo drawing of an analytic run)."""
    from .plots import run_title

    label = title or run_title(result)
    return f"{label} · drawn by MuJoCo" if mujoco else label


# --- the entry point -------------------------------------------------------------------------------
def animate(
    result: SimulationResult,
    robot,
    path: str | Path,
    fps: float = 20.0,
    speed: float = 1.0,
    renderer: str = "auto",
    radius: float | None = None,
    title: str | None = None,
) -> Path:
    """Write an animation of ``result`` to ``path`` (.gif, or .mp4 with imageio-ffmpeg).

    ``robot``: the robot model the run used (for the links). ``fps``: video frames per second;
    ``speed``: simulated seconds per video second (time-lapse factor), so the frame count is
    floor(duration * fps / speed) + 1. ``renderer``: "auto" (MuJoCo if an offscreen OpenGL
    context can be had, else matplotlib with a warning), "matplotlib" or "mujoco" (raises
    :class:`RendererUnavailable` when it cannot render). ``radius``: fingertip radius (m),
    by default :func:`fingertip_radius` of the result. ``title``: the heading's first line, by
    default :func:`adaptive_contact.plots.run_title` (scenario, plant, rate, friction where
    recorded). Returns the path written.
    """

    if renderer not in RENDERERS:
        raise ValueError(f"renderer must be one of {RENDERERS}, got {renderer!r}")
    path = Path(path)
    if path.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"animation file must end in .gif or .mp4, got {path.name!r}")
    if result.t.size == 0:
        raise ValueError("the result has no samples to animate")
    radius = fingertip_radius(result) if radius is None else float(radius)
    idx = frame_indices(result.t, fps, speed)
    path.parent.mkdir(parents=True, exist_ok=True)

    width, height = FRAME_SIZE
    fig = plt.figure(figsize=(width / 100, height / 100), dpi=100)
    scene_top = 1.0 - HEADING_ROWS / height
    scene_bottom = 1.0 - (HEADING_ROWS + SCENE_ROWS) / height
    spatial = result.position_dim == 3
    view = None
    if renderer in ("auto", "mujoco"):
        try:
            view = _MujocoView(result, robot, radius, (width, SCENE_ROWS))
        except RendererUnavailable as exc:
            if renderer == "mujoco":
                plt.close(fig)
                raise
            warnings.warn(f"{exc} Falling back to the matplotlib renderer.", RuntimeWarning, stacklevel=2)
    if view is None:
        rect = [0.12, scene_bottom + 0.06, 0.84, scene_top - scene_bottom - 0.08]
        ax_top = fig.add_axes(rect, projection="3d" if spatial else None)
        view = (_MatplotlibSpatial if spatial else _MatplotlibPlanar)(ax_top, result, robot, radius)
    else:
        view.attach(fig.add_axes([0.0, scene_bottom, 1.0, scene_top - scene_bottom]))
    ax_f = fig.add_axes([0.12, 0.07, 0.84, scene_bottom - 0.12])
    cursor, dot = _force_panel(ax_f, result)
    label = animation_title(result, title, isinstance(view, _MujocoView))
    fig.text(0.5, 1.0 - 0.3 * HEADING_ROWS / height, label, ha="center", va="center", fontsize=9)
    heading = fig.text(0.5, 1.0 - 0.75 * HEADING_ROWS / height, "", ha="center", va="center", fontsize=8)
    ang = angle_between_deg(result.n_hat, result.n_s)
    moving = [*view.artists, cursor, dot, heading]
    background = None
    if view.blit:
        for artist in moving:
            artist.set_animated(True)
        fig.canvas.draw()
        background = fig.canvas.copy_from_bbox(fig.bbox)

    writer = _writer(path, fps)
    try:
        for k in idx:
            view.draw(int(k))
            cursor.set_xdata([result.t[k], result.t[k]])
            dot.set_data([result.t[k]], [result.f[k]])
            heading.set_text(
                f"t = {result.t[k]:5.2f} s   f = {result.f[k]:5.2f} N   f_d = {result.f_d[k]:5.2f} N   "
                f"normal error {ang[k]:5.2f} deg   estimated surface "
                f"{1e3 * estimate_offset(result, int(k)):+.1f} mm (inside +)"
            )
            if background is None:
                fig.canvas.draw()
            else:
                fig.canvas.restore_region(background)
                for artist in moving:
                    fig.draw_artist(artist)
            writer.add(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    finally:
        writer.close()
        if hasattr(view, "close"):
            view.close()
        plt.close(fig)
    return path


# --- analytic vs MuJoCo -----------------------------------------------------------------------------
def _plant_text(r: SimulationResult, default: str) -> str:
    """The plant of ``r`` with its friction where recorded: "MuJoCo plant (friction μ = 0.3)". The
    analytic plant is frictionless by construction (the paper's contact model)."""
    from .plots import friction_text

    plant = str(r.meta.get("plant") or default)
    name = "MuJoCo" if plant == "mujoco" else plant
    if plant == "analytic":
        return f"{name} plant (frictionless)"
    return f"{name} plant ({friction_text(r) or 'friction not recorded'})"


def overlay_figure(
    result_analytic: SimulationResult,
    result_mujoco: SimulationResult,
    path: str | Path | None = None,
    title: str | None = None,
):
    """Figure overlaying two runs: force (with f_d), force difference, along-surface error and the
    normal-estimate angle error (signed for planar runs, linear axis). The title names the
    scenario, both plants with their friction, and the rate; ``title`` replaces its first part.
    Saved to ``path`` (PNG) when given; returns the figure."""
    from .plots import angle_label, rate_text, signed_normal_angle_deg

    a, m = result_analytic, result_mujoco
    k = min(a.t.size, m.t.size)
    fig, ax = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True, constrained_layout=True)
    ax[0, 0].plot(a.t, a.f_d, ":", color="0.4", label=r"$f_d$")
    ax[0, 0].plot(a.t, a.f, color="C0", label="analytic")
    ax[0, 0].plot(m.t, m.f, "--", color="C3", label="MuJoCo")
    ax[0, 0].set_ylabel("force (N)")
    ax[0, 1].plot(a.t[:k], m.f[:k] - a.f[:k], color="C4")
    ax[0, 1].set_ylabel(r"$f_{MuJoCo} - f_{analytic}$ (N)")
    ax[1, 0].plot(a.t, 1e3 * a.e_tan, color="C0", label="analytic")
    ax[1, 0].plot(m.t, 1e3 * m.e_tan, "--", color="C3", label="MuJoCo")
    ax[1, 0].set_ylabel("along-surface error (mm)")
    ax[1, 1].plot(a.t, signed_normal_angle_deg(a), color="C0", label="analytic")
    ax[1, 1].plot(m.t, signed_normal_angle_deg(m), "--", color="C3", label="MuJoCo")
    ax[1, 1].axhline(0.0, color="0.3", lw=0.6)
    ax[1, 1].set_ylabel(angle_label(a))
    for axis in ax.flat:
        axis.grid(True, alpha=0.3)
    for axis in (ax[0, 0], ax[1, 0], ax[1, 1]):
        axis.legend(fontsize=8)
    for axis in ax[1]:
        axis.set_xlabel("t (s)")
    df = np.max(np.abs(m.f[:k] - a.f[:k]))
    de = np.max(np.abs(m.e_tan[:k] - a.e_tan[:k]))
    head = title or str(m.meta.get("scenario") or a.meta.get("scenario") or "run")
    fig.suptitle(
        f"{head}: {_plant_text(a, 'analytic')} vs {_plant_text(m, 'mujoco')} · {rate_text(m)}\n"
        f"max |Δf| = {df:.3g} N, max |Δe_tan| = {1e3 * de:.3g} mm",
        fontsize=10,
    )
    if path is not None:
        from .outdir import replacing

        with replacing(path) as tmp:
            fig.savefig(tmp, dpi=120)
        plt.close(fig)
    return fig
