"""Figures read from a :class:`SimulationResult`: the paper's Figs 4-9, V(t), normal-angle error."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import normal_angle_error_deg  # noqa: E402
from .result import SimulationResult  # noqa: E402


def _tangent_basis(n_s: np.ndarray) -> np.ndarray:
    """(k, d) rows spanning the surface: o for d = 2, two orthonormal vectors for d = 3."""
    if n_s.size == 2:
        return np.array([[-n_s[1], n_s[0]]])
    a = np.eye(3)[np.argmin(np.abs(n_s))]
    o1 = np.cross(n_s, a)
    o1 /= np.linalg.norm(o1)
    return np.array([o1, np.cross(n_s, o1)])


def _new(title, ylabel):
    fig, ax = plt.subplots(figsize=(6.4, 3.6), constrained_layout=True)
    ax.set_title(title)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    return fig, ax


def fig_errors(r: SimulationResult):
    """Fig 4: force error and along-surface position error."""
    fig, ax = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True, constrained_layout=True)
    ax[0].plot(r.t, r.f - r.f_d, color="C0")
    ax[0].set_ylabel(r"$\Delta f$ (N)")
    ax[0].set_title("Force and position error response")
    lab = r"$o^T\Delta p$ (mm)" if r.position_dim == 2 else r"$\|Q_s\Delta p\|$ (mm)"
    ax[1].plot(r.t, 1e3 * r.e_tan, color="C1")
    ax[1].set_ylabel(lab)
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.grid(True, alpha=0.3)
    return fig


def fig_force(r: SimulationResult):
    """Fig 5: desired and actual force."""
    fig, ax = _new("Desired and actual force", "force (N)")
    if r.f_measured is not None:
        ax.plot(r.t, r.f_measured, color="0.7", lw=0.5, label=r"$f$ measured")
    ax.plot(r.t, r.f, label=r"$f$")
    ax.plot(r.t, r.f_d, "--", label=r"$f_d$")
    ax.legend()
    return fig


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
    return fig


def fig_normal(r: SimulationResult):
    """Fig 7: normal estimate components against the true normal."""
    fig, ax = _new("Normal vector estimate", "component")
    for i in range(r.position_dim):
        ax.plot(r.t, r.n_hat[:, i], color=f"C{i}", label=rf"$\hat n_{{{i + 1}}}$")
        ax.plot(r.t, r.n_s[:, i], ":", color=f"C{i}", label=rf"$n_{{s{i + 1}}}$")
    ax.legend(ncol=2)
    return fig


def fig_parameters(r: SimulationResult):
    """Fig 8: theta_hat(t) with the true values."""
    fig, ax = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True, constrained_layout=True)
    ax[0].set_title(r"Parameters' response $\hat\theta(t)$")
    ax[0].plot(r.t, r.theta_hat[:, 0], label=r"$\hat\theta_0$")
    ax[0].plot(r.t, r.theta[:, 0], ":", label=r"$\theta_0$")
    ax[0].set_ylabel(r"$\theta_0$ (m/N)")
    ax[1].plot(r.t, r.theta_hat[:, 1], label=r"$\hat\theta_1$")
    ax[1].plot(r.t, r.theta[:, 1], ":", label=r"$\theta_1$")
    ax[1].set_ylabel(r"$\theta_1$ (m)")
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.legend()
        a.grid(True, alpha=0.3)
    return fig


def fig_torque(r: SimulationResult):
    """Fig 9: control input."""
    fig, ax = _new("Control input", "u (N m or N)")
    for i in range(r.n_joints):
        ax.plot(r.t, r.u[:, i], label=rf"$u_{i + 1}$")
    ax.legend()
    return fig


def fig_lyapunov(r: SimulationResult):
    """V(t) of eq (29), log scale, with V(0) - int W dt where the ODE integrated it."""
    fig, ax = _new("Lyapunov function", "V")
    ax.semilogy(r.t, np.maximum(r.V, 1e-16), label="V(t)")
    if r.W_int is not None:
        ax.semilogy(r.t, np.maximum(r.V[0] - r.W_int, 1e-16), "--", label=r"$V(0)-\int W\,dt$")
    ax.legend()
    return fig


def fig_normal_angle(r: SimulationResult):
    """Angle between n_hat and the true normal."""
    fig, ax = _new("Normal estimate error", "angle (deg)")
    ax.plot(r.t, normal_angle_error_deg(r))
    ax.axhline(1.0, color="0.5", ls=":", lw=1)
    return fig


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
    ax[0].set_title(f"Fault injection: {r.meta.get('scenario', '')}")
    ax[1].plot(r.t, normal_angle_error_deg(r), color="C2")
    ax[1].set_ylabel("n_hat error (deg)")
    ax[2].step(r.t, r.status, where="post", color="C3")
    ax[2].set_yticks(list(STATUS_NAMES), list(STATUS_NAMES.values()), fontsize=7)
    ax[2].set_ylim(-0.5, max(STATUS_NAMES) + 0.5)
    ax[2].set_ylabel("status")
    ax[2].set_xlabel("t (s)")
    for a in ax:
        a.grid(True, alpha=0.3)
    return fig


def fig_overview(r: SimulationResult, title: str = ""):
    """One-page summary: force, tangential error, normal-angle error, V."""
    fig, ax = plt.subplots(2, 2, figsize=(10, 6), sharex=True, constrained_layout=True)
    ax[0, 0].plot(r.t, r.f, label="f")
    ax[0, 0].plot(r.t, r.f_d, "--", label="f_d")
    ax[0, 0].set_ylabel("force (N)")
    ax[0, 0].legend()
    ax[0, 1].plot(r.t, 1e3 * r.e_tan, color="C1")
    ax[0, 1].set_ylabel("along-surface error (mm)")
    ax[1, 0].plot(r.t, normal_angle_error_deg(r), color="C2")
    ax[1, 0].set_ylabel("normal-estimate error (deg)")
    ax[1, 1].semilogy(r.t, np.maximum(r.V, 1e-16), color="C3")
    ax[1, 1].set_ylabel("V")
    for a in ax.flat:
        a.grid(True, alpha=0.3)
    for a in ax[1]:
        a.set_xlabel("t (s)")
    if title:
        fig.suptitle(title)
    return fig


FIGURES = {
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
}


def save_figures(r: SimulationResult, outdir: str | Path) -> list[Path]:
    """Write every figure of :data:`FIGURES` into ``outdir``; returns the paths."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, make in FIGURES.items():
        fig = make(r)
        path = outdir / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
