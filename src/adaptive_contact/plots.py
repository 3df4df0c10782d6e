"""Figures read from a :class:`SimulationResult`: the paper's Figs 4-9, V(t), normal-angle error.

Every figure carries the run's :func:`run_title` (scenario, plant, sampling rate, friction where
the result records it) as its suptitle; :func:`figures` builds them, :func:`save_figures` writes
them. ``fault_injection.png`` is written only for runs with something to show (:func:`has_faults`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import normal_angle_error_deg  # noqa: E402
from .outdir import replacing  # noqa: E402
from .result import SimulationResult  # noqa: E402


# --- what the figures say about the run -----------------------------------------------------------
def plant_name(r: SimulationResult) -> str:
    """The plant that produced ``r``: meta["plant"], else "analytic" (the readable simulator's)."""
    return str(r.meta.get("plant") or "analytic")


def rate_text(r: SimulationResult) -> str:
    """The sampling: "sampled 1000 Hz" for a sampled-data run, "continuous time" for the ODE."""
    if r.mode == "sampled" and r.rate_hz:
        return f"sampled {r.rate_hz:g} Hz"
    return "continuous time" if r.mode == "continuous" else str(r.mode)


def friction_text(r: SimulationResult) -> str:
    """The friction, "friction μ = 0.3", where the result records a coefficient, else ""."""
    mu = r.meta.get("friction")
    if mu is None:
        return ""
    return "frictionless" if float(mu) == 0.0 else f"friction μ = {float(mu):g}"


def run_title(r: SimulationResult) -> str:
    """One line naming the run: "paper · analytic plant · sampled 1000 Hz" (· friction μ = 0.3)."""
    plant = {"mujoco": "MuJoCo"}.get(plant_name(r), plant_name(r))
    parts = [str(r.meta.get("scenario") or "run"), f"{plant} plant", rate_text(r)]
    if friction_text(r):
        parts.append(friction_text(r))
    return " · ".join(parts)


def joint_kinds(r: SimulationResult) -> str:
    """The joints of the robot that produced ``r``: "prismatic", "revolute" or "unknown".

    meta["robot"] (a robot type such as "cartesian" or "planar_2link", or a class name) decides
    where present. Otherwise the kinematics do: only the Cartesian robot has its tip at
    offset + q (J = I), so p - q stays constant while q moves."""
    robot = str(r.meta.get("robot", "")).lower()
    if "cartesian" in robot:
        return "prismatic"
    if "planar" in robot:
        return "revolute"
    n = r.n_joints
    if r.t.size < 2 or r.p.shape[1] < n:
        return "unknown"
    if not np.any(np.ptp(r.q, axis=0) > 1e-9):
        return "unknown"
    rigid = np.ptp(r.p[:, :n] - r.q, axis=0)
    return "prismatic" if np.all(rigid < 1e-9 * max(1.0, float(np.max(np.abs(r.p))))) else "revolute"


def torque_unit(r: SimulationResult) -> str:
    """The unit of u: N·m for revolute joints, N for prismatic ones (docs/conventions.md)."""
    return {"prismatic": "N", "revolute": "N·m"}.get(joint_kinds(r), "N·m or N")


def signed_normal_angle_deg(r: SimulationResult) -> np.ndarray:
    """Angle error of the normal estimate (deg). Planar runs: signed, the counter-clockwise angle
    from n_s to n_hat (phi_hat - phi_s); 3-D runs: the unsigned angle between them."""
    if r.position_dim != 2:
        return normal_angle_error_deg(r)
    ns, nh = r.n_s, r.n_hat
    cross = ns[:, 0] * nh[:, 1] - ns[:, 1] * nh[:, 0]
    dot = np.sum(ns * nh, axis=1)
    return np.degrees(np.arctan2(cross, dot))


def angle_label(r: SimulationResult) -> str:
    if r.position_dim == 2:
        return r"$\hat\varphi - \varphi_s$ (deg)"
    return r"angle($\hat n$, $n_s$) (deg)"


def has_faults(r: SimulationResult) -> bool:
    """Something for ``fault_injection.png`` to show: a supervisor state other than adapting, a
    sensor reading that differs from the true force, or a loss of contact (f <= 0)."""
    if np.any(np.asarray(r.status) != 0):
        return True
    if r.f_measured is not None and not np.array_equal(r.f_measured, r.f):
        return True
    return bool(np.any(np.asarray(r.f) <= 0.0))


# --- figure builders ------------------------------------------------------------------------------
def _titled(fig, r: SimulationResult):
    fig.suptitle(run_title(r), fontsize=10)
    return fig


def _tangent_basis(n_s: np.ndarray) -> np.ndarray:
    """(k, d) rows spanning the surface: o for d = 2, two orthonormal vectors for d = 3."""
    if n_s.size == 2:
        return np.array([[-n_s[1], n_s[0]]])
    a = np.eye(3)[np.argmin(np.abs(n_s))]
    o1 = np.cross(n_s, a)
    o1 /= np.linalg.norm(o1)
    return np.array([o1, np.cross(n_s, o1)])


def _new(title, ylabel):
    fig, ax = plt.subplots(figsize=(6.4, 3.8), constrained_layout=True)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    return fig, ax


def fig_errors(r: SimulationResult):
    """Fig 4: force error and along-surface position error."""
    fig, ax = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True, constrained_layout=True)
    ax[0].plot(r.t, r.f - r.f_d, color="C0")
    ax[0].set_ylabel(r"$\Delta f$ (N)")
    ax[0].set_title("Force and position error response", fontsize=10)
    lab = r"$o^T\Delta p$ (mm)" if r.position_dim == 2 else r"$\|Q_s\Delta p\|$ (mm)"
    ax[1].plot(r.t, 1e3 * r.e_tan, color="C1")
    ax[1].set_ylabel(lab)
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.grid(True, alpha=0.3)
    return _titled(fig, r)


def fig_force(r: SimulationResult):
    """Fig 5: desired and actual force."""
    fig, ax = _new("Desired and actual force", "force (N)")
    if r.f_measured is not None:
        ax.plot(r.t, r.f_measured, color="0.7", lw=0.5, label=r"$f$ measured")
    ax.plot(r.t, r.f, label=r"$f$")
    ax.plot(r.t, r.f_d, "--", label=r"$f_d$")
    ax.legend()
    return _titled(fig, r)


def fig_tangent(r: SimulationResult):
    """Fig 6: desired and actual position along the (true, initial) surface."""
    basis = _tangent_basis(r.n_s[0])
    d = r.position_dim
    fig, ax = _new("Desired and actual tangent position", "position along surface (m)")
    for i, o in enumerate(basis):
        sub = "" if basis.shape[0] == 1 else f"_{i + 1}"
        ax.plot(r.t, r.p[:, :d] @ o, color=f"C{i}", label=rf"$o{sub}^T p$")
        ax.plot(r.t, r.p_d[:, :d] @ o, "--", color=f"C{i}", label=rf"$o{sub}^T p_d$")
    ax.legend()
    return _titled(fig, r)


def fig_normal(r: SimulationResult):
    """Fig 7: normal estimate components against the true normal."""
    fig, ax = _new("Normal vector estimate", "component (unitless)")
    for i in range(r.position_dim):
        ax.plot(r.t, r.n_hat[:, i], color=f"C{i}", label=rf"$\hat n_{{{i + 1}}}$")
        ax.plot(r.t, r.n_s[:, i], ":", color=f"C{i}", label=rf"$n_{{s{i + 1}}}$")
    ax.legend(ncol=2)
    return _titled(fig, r)


def fig_parameters(r: SimulationResult):
    """Fig 8: theta_hat(t) with the true values."""
    fig, ax = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True, constrained_layout=True)
    ax[0].set_title(r"Parameters' response $\hat\theta(t)$", fontsize=10)
    mu = float(r.meta.get("mu", 1.0) or 1.0)
    ax[0].plot(r.t, r.theta_hat[:, 0], label=r"$\hat\theta_0$")
    ax[0].plot(r.t, r.theta[:, 0], ":", label=r"$\theta_0$")
    ax[0].set_ylabel(r"$\theta_0$ (m/N)" if mu == 1.0 else rf"$\theta_0$ (m/N$^{{1/{mu:g}}}$)")
    ax[1].plot(r.t, r.theta_hat[:, 1], label=r"$\hat\theta_1$")
    ax[1].plot(r.t, r.theta[:, 1], ":", label=r"$\theta_1$")
    ax[1].set_ylabel(r"$\theta_1$ (m)")
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.legend()
        a.grid(True, alpha=0.3)
    return _titled(fig, r)


def fig_torque(r: SimulationResult):
    """Fig 9: control input, N·m per revolute joint, N per prismatic joint; the arm's effort
    limits (``meta["effort_limit"]``, from a URDF) dashed, in each joint's colour."""
    fig, ax = _new("Control input", f"u ({torque_unit(r)})")
    limits = r.meta.get("effort_limit")
    for i in range(r.n_joints):
        ax.plot(r.t, r.u[:, i], color=f"C{i}", label=rf"$u_{i + 1}$")
        if limits is not None and np.isfinite(limits[i]) and limits[i] > 0:
            for sign in (1.0, -1.0):
                ax.axhline(sign * limits[i], color=f"C{i}", ls="--", lw=0.8, alpha=0.6)
    if limits is not None:
        ax.plot([], [], "k--", lw=0.8, label="effort limits")
    ax.legend()
    return _titled(fig, r)


def is_spatial(r: SimulationResult) -> bool:
    """A run in 3-D (the surface is a plane, not a line)."""
    return r.n_s.shape[1] == 3


def fig_surface_path(r: SimulationResult):
    """The fingertip's path and the desired path on the true surface, in the plane's own axes
    (two unit vectors orthogonal to n_s(0)), in mm about the first sample."""
    n = r.n_s[0] / np.linalg.norm(r.n_s[0])
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    origin = r.p_d[0, :3]
    fig, ax = plt.subplots(figsize=(5.2, 5.0), constrained_layout=True)
    for data, style, label in ((r.p_d, "--", "desired $p_d$"), (r.p, "-", "fingertip $p$")):
        rel = (data[:, :3] - origin) * 1e3
        ax.plot(rel @ a, rel @ b, style, label=label)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("along the surface, axis 1 (mm)")
    ax.set_ylabel("along the surface, axis 2 (mm)")
    ax.set_title("Path on the surface (projected on its plane at t = 0)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend()
    return _titled(fig, r)


def fig_lyapunov(r: SimulationResult):
    """V(t) of eq (29) in J, log scale (V >= 0), with V(0) - int W dt where the ODE integrated it.

    V(0) - int W dt can cross zero; where it does, it is drawn on a linear axis below."""
    if r.W_int is None:
        fig, ax = _new("Lyapunov function", "V (J)")
        ax.semilogy(r.t, np.maximum(r.V, 1e-16), label="V(t)")
        ax.legend()
        return _titled(fig, r)
    fig, ax = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True, constrained_layout=True)
    ax[0].set_title("Lyapunov function", fontsize=10)
    ax[0].semilogy(r.t, np.maximum(r.V, 1e-16), label="V(t)")
    ax[0].set_ylabel("V (J)")
    ax[0].legend()
    ax[1].plot(r.t, r.V - (r.V[0] - r.W_int), color="C1")
    ax[1].set_ylabel(r"$V - (V(0)-\int W\,dt)$ (J)")
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.grid(True, alpha=0.3)
    return _titled(fig, r)


def fig_normal_angle(r: SimulationResult):
    """Angle between n_hat and the true normal: signed for planar runs, linear axis, +-1 deg band."""
    fig, ax = _new("Normal estimate error", angle_label(r))
    ax.plot(r.t, signed_normal_angle_deg(r))
    for level in (1.0, -1.0) if r.position_dim == 2 else (1.0,):
        ax.axhline(level, color="0.5", ls=":", lw=1)
    ax.axhline(0.0, color="0.3", lw=0.6)
    return _titled(fig, r)


def fig_fault(r: SimulationResult):
    """Fault injection: force, f_d, normal-estimate error and the supervisor status over time."""
    from .controller.safety import STATUS_NAMES

    fig, ax = plt.subplots(
        3,
        1,
        figsize=(7.5, 6.5),
        sharex=True,
        constrained_layout=True,
        gridspec_kw={"height_ratios": [2, 1, 1]},
    )
    if r.f_measured is not None:
        ax[0].plot(r.t, r.f_measured, color="0.75", lw=0.5, label="f measured")
    ax[0].plot(r.t, r.f, color="C0", label="f (true)")
    ax[0].plot(r.t, r.f_d, "--", color="C1", label="f_d")
    ax[0].set_ylabel("force (N)")
    ax[0].legend(loc="upper right")
    ax[0].set_title("Fault injection: force, normal estimate, supervisor state", fontsize=10)
    ax[1].plot(r.t, signed_normal_angle_deg(r), color="C2")
    ax[1].set_ylabel(angle_label(r))
    ax[2].step(r.t, r.status, where="post", color="C3")
    ax[2].set_yticks(list(STATUS_NAMES), list(STATUS_NAMES.values()), fontsize=7)
    ax[2].set_ylim(-0.5, max(STATUS_NAMES) + 0.5)
    ax[2].set_ylabel("status")
    ax[2].set_xlabel("t (s)")
    for a in ax:
        a.grid(True, alpha=0.3)
    return _titled(fig, r)


def fig_overview(r: SimulationResult, title: str = ""):
    """One-page summary: force, tangential error, normal-angle error, V."""
    fig, ax = plt.subplots(2, 2, figsize=(10, 6), sharex=True, constrained_layout=True)
    ax[0, 0].plot(r.t, r.f, label="f")
    ax[0, 0].plot(r.t, r.f_d, "--", label="f_d")
    ax[0, 0].set_ylabel("force (N)")
    ax[0, 0].legend()
    ax[0, 1].plot(r.t, 1e3 * r.e_tan, color="C1")
    ax[0, 1].set_ylabel("along-surface error (mm)")
    ax[1, 0].plot(r.t, signed_normal_angle_deg(r), color="C2")
    ax[1, 0].set_ylabel("normal-estimate error\n" + angle_label(r))
    ax[1, 0].axhline(0.0, color="0.3", lw=0.6)
    ax[1, 1].semilogy(r.t, np.maximum(r.V, 1e-16), color="C3")
    ax[1, 1].set_ylabel("V (J)")
    for a in ax.flat:
        a.grid(True, alpha=0.3)
    for a in ax[1]:
        a.set_xlabel("t (s)")
    _titled(fig, r)
    if title:
        fig.suptitle(f"{title} · {run_title(r)}", fontsize=10)
    return fig


FIGURES: dict[str, Callable] = {
    "fig4_errors.png": fig_errors,
    "fig5_force.png": fig_force,
    "fig6_tangent_position.png": fig_tangent,
    "fig7_normal_estimate.png": fig_normal,
    "fig8_parameters.png": fig_parameters,
    "fig9_control_input.png": fig_torque,
    "lyapunov.png": fig_lyapunov,
    "normal_angle_error.png": fig_normal_angle,
    "overview.png": fig_overview,
    "fault_injection.png": fig_fault,
    "surface_path.png": fig_surface_path,
}
# Figures drawn only when the run has something for them to show.
CONDITIONS: dict[str, Callable[[SimulationResult], bool]] = {
    "fault_injection.png": has_faults,
    "surface_path.png": is_spatial,
}


def figure_names(r: SimulationResult) -> list[str]:
    """The file names of the figures :func:`save_figures` writes for ``r``."""
    return [name for name in FIGURES if CONDITIONS.get(name, lambda _: True)(r)]


def figures(r: SimulationResult) -> dict:
    """The figures of ``r`` by file name (matplotlib Figures; close them with ``plt.close``)."""
    return {name: FIGURES[name](r) for name in figure_names(r)}


def save_figures(r: SimulationResult, outdir: str | Path) -> list[Path]:
    """Write the figures of :func:`figure_names` into ``outdir``; returns the paths."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    paths = []
    with np.errstate(all="ignore"):  # a diverged run's non-finite values are plotted as gaps
        for name in figure_names(r):
            fig = FIGURES[name](r)
            path = outdir / name
            try:
                with replacing(path) as tmp:
                    fig.savefig(tmp, dpi=110)
            finally:
                plt.close(fig)
            paths.append(path)
    return paths
