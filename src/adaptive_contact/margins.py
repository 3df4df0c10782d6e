"""Know before you run: the sampled loop's stability from its linearisation.

The map of one control period of the actual discrete loop takes the loop's state z_k to z_{k+1}:
the controller reads (q_k, qd_k, f_k) (the force through the sensor's delay line and the
supervisor's low-pass filter, when configured), computes the torque and steps its estimates
(the discretised laws with the projection), and the plant advances one period under the held
torque (RK4, its sub-steps). :class:`Loop` is that map, written with the very objects
``simulate`` steps (``controller.step``, ``plant.advance``), so the analysis linearises the loop
that runs, not a model of it.

At a frozen time t_j on the nominal trajectory (the map iterated from the initial state), the
Jacobian A_j = dz_{k+1}/dz_k (central differences) has eigenvalues z_i. Directions of the
estimates that the trajectory does not excite leave the map unchanged: they sit at z = 1 to
round-off and are counted as ``neutral``, not as instability. The spectral radius rho over the
other modes decides stability (< 1), and the contact mode (of the modes oscillating at 2 Hz or
more, the one with the largest |z|) gives a frequency and a damping ratio. The stiffness limit at a
rate and delay is where rho crosses 1 (bracketed, then bisected in log k_s, with the estimate
k_s_hat(0) kept at the scenario's ratio).

rho is taken over frozen times every 0.25 s of the run. At an equilibrium (constant
references) it decides stability exactly; along a time-varying trajectory it is a sufficient
condition (conservative): a mode with |z| > 1 in a window of the trajectory grows only there
(docs/robustness.md measures both).

The continuous-time loop's eigenvalues (the Jacobian of the closed-loop vector field) are
computed beside it, and python-control's ``stability_margins`` gives the gain and phase margins
of the loop broken at the force measurement (the open-loop map with f_meas as its input).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from .controller import Measurement
from .errors import ScenarioError

#: Eigenvalues within this distance of z = 1 are neutral (unexcited estimate directions).
NEUTRAL_TOL = 1e-6
#: The contact mode oscillates at least this fast (Hz); the estimates' modes are slower.
CONTACT_MIN_HZ = 2.0
#: Frozen times (s) on the nominal trajectory at which the map is linearised: every quarter
#: second up to the run's duration (at most 30 s).
FROZEN_TIMES = tuple(0.25 * i for i in range(121))
#: The largest force-sensor delay (samples) analysed: each sample is a state of the map, whose
#: Jacobian is dense.
MAX_DELAY = 1000
#: The range (N/m) in which the stiffness limit is looked for.
K_LO, K_HI = 1e1, 1e9


@dataclass(frozen=True)
class Modes:
    """The linearised one-period map at frozen time ``t``: ``rho`` (spectral radius over the
    modes that can move), ``neutral`` (eigenvalues at z = 1), the fast (contact) mode as its
    eigenvalue ``contact_z``, frequency ``contact_hz`` and damping ratio ``contact_damping``, and
    every eigenvalue."""

    t: float
    rho: float
    neutral: int
    contact_z: complex
    contact_hz: float
    contact_damping: float
    eigenvalues: np.ndarray

    def as_dict(self) -> dict:
        return {
            "t": self.t,
            "rho": self.rho,
            "neutral_modes": self.neutral,
            "contact_mode": {
                "z": [self.contact_z.real, self.contact_z.imag],
                "frequency_hz": self.contact_hz,
                "damping_ratio": self.contact_damping,
            },
        }


def modes_of(A: np.ndarray, dt: float, t: float = 0.0) -> Modes:
    """:class:`Modes` of a one-period map's Jacobian A (period dt)."""
    z = np.linalg.eigvals(A)
    neutral = np.abs(z - 1.0) < NEUTRAL_TOL
    moving = z[~neutral]
    if moving.size == 0:
        return Modes(t, 0.0, int(neutral.sum()), 0j, 0.0, 1.0, z)
    s = np.log(moving.astype(complex)) / dt  # the continuous-time equivalent of each mode
    # the contact mode: of the modes oscillating at CONTACT_MIN_HZ or more, the least damped per
    # period (largest |z|); without any, the fastest mode
    fast_osc = np.abs(s.imag) >= 2 * np.pi * CONTACT_MIN_HZ
    if fast_osc.any():
        fast = int(np.argmax(np.where(fast_osc, np.abs(moving), -1.0)))
    else:
        fast = int(np.argmax(np.abs(s)))
    wn = abs(s[fast])
    return Modes(
        t,
        float(np.max(np.abs(moving))),
        int(neutral.sum()),
        complex(moving[fast]),
        float(abs(s[fast].imag) / (2 * np.pi)),
        float(-s[fast].real / wn) if wn > 0 else 1.0,
        z,
    )


def _sensor_delay(plant) -> int:
    """The force sensor's delay (samples) among the plant's wrappers (0 without one)."""
    while plant is not None:
        force = getattr(plant, "force", None)
        if force is not None and hasattr(force, "delay_samples"):
            return int(force.delay_samples)
        plant = getattr(plant, "plant", None)
    return 0


class Loop:
    """The one-period map of a built set-up's sampled loop at ``rate_hz`` with ``delay`` samples
    of force-sensor delay (None: the set-up's own). State z = [q, qd, theta_hat, n_hat, delta_F,
    the force filter's state (supervised controllers with a filter), the delay line (newest
    first)]. Noise, bias, quantisation and torque limits are left out: the map is the loop's
    smooth part."""

    def __init__(self, setup, rate_hz: float, delay: int | None = None):
        from .controller.safety import S_FFILT, SupervisedController
        from .plants import AnalyticPlant

        plant = setup.plant
        base = getattr(plant, "unwrapped", plant)
        if not isinstance(base, AnalyticPlant):
            raise ScenarioError(
                "the stability analysis linearises the analytic plant; build the scenario's analytic plant"
            )
        self.delay = int(delay if delay is not None else _sensor_delay(plant))
        if not 0 <= self.delay <= MAX_DELAY:
            raise ScenarioError(
                f"the force-sensor delay must be 0 to {MAX_DELAY} samples for the analysis (each is a "
                f"state of the linearised map), got {self.delay}"
            )
        self.plant, self.controller, self.references = base, setup.controller, setup.references
        self.dt = 1.0 / float(rate_hz)
        self.n = base.n_joints
        self.state0 = setup.initial.controller
        self.supervised = isinstance(self.controller, SupervisedController)
        self._ffilt = S_FFILT
        self.filtered = self.supervised and self.controller.config.force_filter_hz is not None

    # ----------------------------------------------------------------------------- packing
    def _inner(self, state):
        return state.inner if self.supervised else state

    def pack(self, x, state, hist) -> np.ndarray:
        parts = [x, self._inner(state).as_vector()]
        if self.filtered:
            parts.append([state.sup[self._ffilt]])
        parts.append(hist)
        return np.concatenate(parts)

    def unpack(self, z, like):
        n2 = 2 * self.n
        inner_like = self._inner(like)
        k = inner_like.as_vector().size
        x = z[:n2]
        inner = inner_like.from_vector(z[n2 : n2 + k])
        o = n2 + k
        if self.supervised:
            sup = like.sup.copy()
            if self.filtered:
                sup[self._ffilt] = z[o]
                o += 1
            state = replace(like, inner=inner, sup=sup)
        else:
            state = inner
        return x, state, z[o : o + self.delay]

    def point(self, t, q, qd, inner, f_history):
        """(z, like) of the loop at time t from a recorded state: joints, the controller's
        estimates ``inner`` (a ControllerState), and the true force at this and the previous
        samples, newest first (the delay line; the filter's state is taken as the force now)."""
        x = np.concatenate([q, qd])
        if self.supervised:
            from .controller.safety import supervisor_init

            like = replace(self.state0, inner=inner, sup=supervisor_init(q, qd, f_history[0]))
        else:
            like = inner
        hist = np.asarray(f_history[1 : 1 + self.delay], dtype=float)
        if hist.size < self.delay:
            hist = np.concatenate([hist, np.full(self.delay - hist.size, f_history[-1])])
        return self.pack(x, like, hist), like

    # --------------------------------------------------------------------------------- map
    def step(self, z, t, like, f_meas=None):
        """z_{k+1} from z_k at time t (like: a controller state carrying the fixed parts).
        ``f_meas`` given: the controller reads it instead of the sensor (the loop broken at the
        force measurement). Returns (z_next, next controller state)."""
        x, state, hist = self.unpack(z, like)
        q, qd = self.plant.joint_state(x)
        f_true = self.plant.measure(x, t).f
        f_sensor = hist[-1] if self.delay else f_true
        hist_next = np.concatenate([[f_true], hist[:-1]]) if self.delay else hist
        meas = Measurement(t, q, qd, f_sensor if f_meas is None else f_meas)
        u, state_next, _ = self.controller.step(state, meas, self.references.at(t), self.dt)
        x_next = self.plant.advance(x, u, t, self.dt)
        return self.pack(x_next, state_next, hist_next), state_next

    def jacobian(self, z, t, like, rel=1e-6):
        """dz_{k+1}/dz_k at (z, t) by central differences."""
        return central_jacobian(lambda v: self.step(v, t, like)[0], z, rel)

    def broken_at_force(self, z, t, like, rel=1e-6):
        """(A, B, C) of the loop broken at the force measurement: z_{k+1} = A z_k + B f_meas,
        and what the controller would read is C z_k (f_true of the joint state, or the oldest
        entry of the delay line)."""
        n2 = 2 * self.n
        f0 = self.plant.measure(z[:n2], t).f
        A = central_jacobian(lambda v: self.step(v, t, like, f0)[0], z, rel)
        B = central_jacobian(lambda f: self.step(z, t, like, f[0])[0], np.array([f0]), rel)
        C = np.zeros((1, z.size))
        if self.delay:
            C[0, -1] = 1.0
        else:
            C[0, :n2] = central_jacobian(lambda x: np.array([self.plant.measure(x, t).f]), z[:n2], rel)[0]
        return A, B, C


def central_jacobian(f, z, rel=1e-6) -> np.ndarray:
    """df/dz at z by central differences, the step in each coordinate rel * max(1, |z_i|)."""
    cols = []
    for i in range(z.size):
        h = rel * max(1.0, abs(z[i]))
        zp, zm = z.copy(), z.copy()
        zp[i] += h
        zm[i] -= h
        cols.append((f(zp) - f(zm)) / (2 * h))
    return np.column_stack(cols)


def nominal_points(setup, rate_hz: float, times):
    """The nominal trajectory at the frozen ``times``: the set-up run noise-free (its analytic
    plant without sensor or actuator models) at ``rate_hz`` on the fastest engine that runs it,
    and its recorded states (t, q, qd, estimates, true forces newest first) at those times that
    the run reached in contact."""
    from .runner import run
    from .simulation import SampledData

    plant = getattr(setup.plant, "unwrapped", setup.plant)
    clean = replace(setup, plant=plant)
    record = run(clean, SampledData(rate_hz), engine="auto")
    res = record.result
    if res is None:
        raise ScenarioError(f"the nominal run failed: {record.reason}")
    template = setup.initial.controller
    template = getattr(template, "inner", template)
    out = []
    for t in times:
        j = int(round(t * rate_hz))
        if j >= res.t.size or not np.isfinite(res.q[j]).all() or not res.f[j] > 0:
            break
        inner = replace(
            template,
            theta_hat=res.theta_hat[j].copy(),
            n_hat=res.n_hat[j].copy(),
            delta_F=float(res.delta_F[j]),
        )
        out.append((float(res.t[j]), res.q[j].copy(), res.qd[j].copy(), inner, res.f[j::-1][:64].copy()))
    return out


def continuous_eigenvalues(setup, t: float = 0.0, rel: float = 1e-6) -> np.ndarray:
    """Eigenvalues (1/s) of the continuous-time closed loop's Jacobian at the initial state and
    time t: z' = [qd, qdd, theta_hat', n_hat', delta_F'] with the plain controller."""
    plant = getattr(setup.plant, "unwrapped", setup.plant)
    ctrl = getattr(setup.controller, "controller", setup.controller)
    template = setup.initial.controller
    template = getattr(template, "inner", template)
    n = plant.n_joints
    z0 = np.concatenate([plant.reset(setup.initial.q, setup.initial.qd), template.as_vector()])

    def field(z):
        x = z[: 2 * n]
        state = template.from_vector(z[2 * n :])
        u, rates, _ = ctrl.evaluate(state, plant.measure(x, t), setup.references.at(t))
        return np.concatenate([plant.derivative(x, u, t), rates.as_vector()])

    A = central_jacobian(field, z0, rel)
    return np.linalg.eigvals(A)


@dataclass(frozen=True)
class Analysis:
    """The sampled loop of a set-up at ``rate_hz`` and ``delay`` samples: :class:`Modes` at each
    frozen time reached (``modes``), the worst of them (``worst``), the gain margin (factor) and
    phase margin (deg) of the loop broken at the force measurement at the worst point
    (python-control; None where the loop gain never crosses), and the continuous-time loop's
    eigenvalues at t = 0. ``reached`` is False when the nominal trajectory stopped (non-finite or
    out of contact) before the last frozen time."""

    rate_hz: float
    delay: int
    modes: tuple
    worst: Modes
    gain_margin: float | None
    phase_margin_deg: float | None
    continuous: np.ndarray
    reached: bool

    @property
    def rho(self) -> float:
        return self.worst.rho

    @property
    def stable(self) -> bool:
        """rho < 1 at every frozen time reached (a sufficient condition)."""
        return self.reached and self.rho < 1.0

    @property
    def contact_abs_z(self) -> float:
        """The contact mode's largest |z| over the frozen times."""
        return max(abs(m.contact_z) for m in self.modes)

    def as_dict(self) -> dict:
        c = self.continuous
        return {
            "rate_hz": self.rate_hz,
            "delay_samples": self.delay,
            "rho": self.rho,
            "stable": self.stable,
            "contact_mode_max_abs_z": self.contact_abs_z,
            "trajectory_reached_every_frozen_time": self.reached,
            "worst": self.worst.as_dict(),
            "frozen_times": [m.as_dict() for m in self.modes],
            "force_loop_gain_margin": self.gain_margin,
            "force_loop_phase_margin_deg": self.phase_margin_deg,
            "continuous_eigenvalues": [[float(v.real), float(v.imag)] for v in c],
            "continuous_max_real_part": float(np.max(c.real)) if c.size else None,
        }


def _frozen(duration: float, times) -> list[float]:
    return [t for t in times if t <= duration + 1e-12] or [0.0]


def frozen_modes(setup, rate_hz: float, delay: int | None = None, times=FROZEN_TIMES):
    """The set-up's :class:`Loop` at ``rate_hz``, its points (t, z, like) on the nominal run at
    the frozen times up to the duration, the :class:`Modes` at each, and whether the run
    reached every frozen time (in contact, finite)."""
    loop = Loop(setup, rate_hz, delay)
    wanted = _frozen(setup.duration, times)
    points = [(t, *loop.point(t, *rest)) for t, *rest in nominal_points(setup, rate_hz, wanted)]
    modes = tuple(modes_of(loop.jacobian(z, t, like), loop.dt, t) for t, z, like in points)
    return loop, points, modes, len(points) == len(wanted)


def analyse(setup, rate_hz: float | None = None, delay: int | None = None, times=FROZEN_TIMES) -> Analysis:
    """Linearise the set-up's sampled loop at ``rate_hz`` (default its own) along its nominal
    trajectory and report its modes (:class:`Analysis`)."""
    import control

    rate = float(rate_hz if rate_hz is not None else getattr(setup.mode, "rate_hz", 1000.0))
    loop, points, modes, reached = frozen_modes(setup, rate, delay, times)
    if not points:
        raise ScenarioError("the loop leaves contact or diverges before its first frozen time")
    worst_i = int(np.argmax([m.rho for m in modes]))
    t, z, like = points[worst_i]
    A, B, C = loop.broken_at_force(z, t, like)
    gm = pm = None
    try:
        # the loop closes by f_meas = C z (positive feedback): margins of -L in control's convention
        sys = control.ss(A, B, -C, np.zeros((1, 1)), loop.dt)
        with warnings.catch_warnings():  # control falls back to its frequency-response method
            warnings.simplefilter("ignore", UserWarning)
            g, p, *_ = control.stability_margins(sys)
        gm = float(g) if np.isfinite(g) else None
        pm = float(p) if np.isfinite(p) else None
    except (ValueError, np.linalg.LinAlgError):
        pass
    return Analysis(
        rate,
        loop.delay,
        modes,
        modes[worst_i],
        gm,
        pm,
        continuous_eigenvalues(setup),
        reached,
    )


def _at_stiffness(sc, k: float):
    """The scenario with true stiffness k and the estimate k_s_hat(0) at the scenario's ratio."""
    from .scenarios.loader import validate

    raw = sc.model_dump(exclude_none=True)
    k0 = sc.contact.stiffness
    raw["contact"]["stiffness"] = float(k)
    surface = raw.get("surface", {})  # the analysis is of this stiffness: no stiffness events
    surface["events"] = [ev for ev in surface.get("events", []) if ev.get("type") != "stiffness"]
    if raw.get("safety", {}).get("stiffness_limit") == "analysis":
        raw["safety"]["stiffness_limit"] = None
    e = raw["estimates"]
    if "stiffness" in e:
        e["stiffness"] = float(e["stiffness"] * k / k0)
    else:
        mu = sc.controller.mu if sc.controller.mu is not None else sc.contact.exponent
        e["theta0"] = float(e["theta0"] * (k0 / k) ** (1.0 / mu))
    return validate(raw, f"{sc.name} at k_s = {k:.4g} N/m")


def radii_at_stiffness(sc, k: float, rate_hz: float, delay: int | None = None, times=FROZEN_TIMES):
    """(rho, |z| of the contact mode), the worst over the frozen times, of the scenario's sampled
    loop at true stiffness k; (inf, inf) where its nominal trajectory diverges or loses contact
    before the last frozen time."""
    from .scenarios import build

    _, _, modes, reached = frozen_modes(build(_at_stiffness(sc, k)), rate_hz, delay, times)
    if not reached:
        return float("inf"), float("inf")
    return max(m.rho for m in modes), max(abs(m.contact_z) for m in modes)


def rho_at_stiffness(sc, k: float, rate_hz: float, delay: int | None = None, times=FROZEN_TIMES) -> float:
    """The spectral radius of the scenario's sampled loop at true stiffness k (inf where its
    nominal trajectory diverges or loses contact before the last frozen time)."""
    return radii_at_stiffness(sc, k, rate_hz, delay, times)[0]


def stiffness_limit(sc, rate_hz: float, delay: int | None = None, times=FROZEN_TIMES, rtol: float = 0.01):
    """The stiffness (N/m) at which the contact mode of the scenario's sampled loop crosses
    |z| = 1 (the worst over the frozen times) at ``rate_hz`` and ``delay``, a nominal run that
    diverges or loses contact counting as beyond it: bracketed from the scenario's own stiffness
    by factors of 2, then bisected in log k_s to ``rtol``. None when no crossing lies in [K_LO, K_HI] (or no
    stiffness there gives a set-up that builds)."""

    def stable(k):
        try:
            return radii_at_stiffness(sc, k, rate_hz, delay, times)[1] < 1.0
        except ScenarioError:
            return None

    k0 = float(sc.contact.stiffness)
    s0 = stable(k0)
    if s0 is None:
        return None
    lo = hi = k0
    while True:  # walk out by factors of two until the verdict flips
        k = hi * 2.0 if s0 else lo / 2.0
        if not K_LO <= k <= K_HI:
            return None
        verdict = stable(k)
        if verdict is None:
            return None
        if s0:
            lo, hi = hi, k
        else:
            lo, hi = k, lo
        if verdict != s0:
            break
    while hi / lo > 1.0 + rtol:
        mid = float(np.sqrt(lo * hi))
        verdict = stable(mid)
        if verdict is None:
            return None
        if verdict:
            lo = mid
        else:
            hi = mid
    return float(np.sqrt(lo * hi))


def stability_region(sc, rates, stiffnesses, delay: int | None = None, times=FROZEN_TIMES, progress=None):
    """The contact mode's |z| (the worst over the frozen times; len(rates) x len(stiffnesses))
    of the scenario's sampled loop over a grid of rates (Hz) and true stiffnesses (N/m); inf
    where the nominal trajectory diverges or loses contact, nan where no set-up builds.
    ``progress`` is called after each cell."""
    grid = np.full((len(rates), len(stiffnesses)), np.nan)
    for i, rate in enumerate(rates):
        for j, k in enumerate(stiffnesses):
            try:
                grid[i, j] = radii_at_stiffness(sc, k, rate, delay, times)[1]
            except ScenarioError:
                pass
            if progress is not None:
                progress()
    return grid


def region(
    sc,
    rate_hz: float,
    limit: float | None,
    n_k: int = 11,
    n_rates: int = 7,
    delays=(),
    delay=None,
    progress=None,
) -> dict:
    """The stability region around the scenario: the contact mode's |z| over n_rates rates
    (rate_hz / 4 to 4 rate_hz) x n_k stiffnesses (limit / 8 to 4 limit, or k_s / 10 to 30 k_s
    without a limit), and the stiffness limit at rate_hz for each of ``delays`` (samples).
    ``progress`` is called after each cell and each delay."""
    k0 = sc.contact.stiffness
    ks = np.geomspace(k0 / 10, k0 * 30, n_k) if limit is None else np.geomspace(limit / 8, limit * 4, n_k)
    rates = np.geomspace(rate_hz / 4, rate_hz * 4, n_rates)
    grid = stability_region(sc, rates, ks, delay, progress=progress)
    delay_limits = []
    for dl in delays:
        delay_limits.append(stiffness_limit(sc, rate_hz, dl))
        if progress is not None:
            progress()
    return {
        "rates_hz": rates.tolist(),
        "stiffnesses": ks.tolist(),
        "contact_abs_z": [[float(v) if np.isfinite(v) else None for v in row] for row in grid],
        "delay_samples": list(delays),
        "stiffness_limit_by_delay": delay_limits,
        "grid": grid,  # the array (inf: the nominal run diverged or lost contact; nan: no build)
    }


def region_figure(path, sc, rate_hz, reg: dict, limit):
    """The stability region :func:`region` computed, over rate x k_s (the contact mode's |z| as
    colour, its contour at 1, the scenario and its predicted limit marked), beside the stiffness
    limit against the force-sensor delay."""
    rates, stiffnesses, grid = np.asarray(reg["rates_hz"]), np.asarray(reg["stiffnesses"]), reg["grid"]
    delays, delay_limits = reg["delay_samples"], reg["stiffness_limit_by_delay"]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    from .outdir import replacing

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.4), constrained_layout=True)
    shown = np.where(np.isfinite(grid), grid, np.nan)
    lo = np.nanmin(shown) if np.isfinite(shown).any() else 0.99
    hi = np.nanmax(shown) if np.isfinite(shown).any() else 1.01
    norm = TwoSlopeNorm(vcenter=1.0, vmin=min(lo, 0.999), vmax=max(hi, 1.001))
    mesh = ax[0].pcolormesh(stiffnesses, rates, shown, shading="nearest", cmap="RdYlGn_r", norm=norm)
    diverged = ~np.isfinite(grid) & ~np.isnan(grid)
    if diverged.any():
        kk, rr = np.meshgrid(stiffnesses, rates)
        ax[0].plot(kk[diverged], rr[diverged], "kx", ms=5, label="nominal run diverged or lost contact")
    if np.isfinite(shown).sum() >= 4 and np.nanmin(shown) < 1.0 < np.nanmax(
        np.where(np.isfinite(grid), grid, 2.0)
    ):
        ax[0].contour(stiffnesses, rates, np.where(np.isfinite(grid), grid, 2.0), levels=[1.0], colors="k")
    fig.colorbar(mesh, ax=ax[0], label="contact mode |z| (worst frozen time)")
    ax[0].plot([sc.contact.stiffness], [rate_hz], "o", mfc="w", mec="k", ms=8, label="this scenario")
    if limit is not None:
        ax[0].plot([limit], [rate_hz], "D", color="k", ms=6, label=f"limit {limit:.3g} N/m")
    ax[0].set(xscale="log", yscale="log", xlabel="true stiffness k_s (N/m)", ylabel="controller rate (Hz)")
    ax[0].set_title("the sampled loop's contact mode (|z| < 1: green)")
    ax[0].legend(loc="upper left", fontsize=8)
    finite = [(d, v) for d, v in zip(delays, delay_limits, strict=True) if v is not None]
    if finite:
        ax[1].plot([d for d, _ in finite], [v for _, v in finite], "o-")
    ax[1].axhline(sc.contact.stiffness, color="k", ls=":", label="this scenario's k_s")
    ax[1].set(yscale="log", xlabel="force-sensor delay (samples)", ylabel="stiffness limit (N/m)")
    ax[1].set_title(f"stiffness limit against delay at {rate_hz:g} Hz")
    ax[1].legend(fontsize=8)
    fig.suptitle(f"{sc.name}: where the contact mode of the linearised one-period map crosses |z| = 1")
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


_LIMITS: dict = {}


def cached_stiffness_limit(sc) -> float | None:
    """:func:`stiffness_limit` of a sampled scenario at its own rate and sensor delay, computed
    once per process for each scenario (its full contents, the stiffness limit keys aside)."""
    import json

    raw = sc.model_dump(exclude_none=True)
    raw.get("safety", {}).pop("stiffness_limit", None)
    raw.get("safety", {}).pop("stiffness_limit_rate_hz", None)
    key = json.dumps(raw, sort_keys=True, default=str)
    if key not in _LIMITS:
        _LIMITS[key] = stiffness_limit(sc, float(sc.simulation.rate_hz))
    return _LIMITS[key]
