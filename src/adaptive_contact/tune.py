"""Gain tuning by CMA-ES, robust over a distribution of scenario fields (``adaptive-contact tune``).

The gains of the scenario's controller (the adaptive law's alpha, beta, gamma, k_f, D, Gamma,
Gamma_n, or a baseline's, :data:`GAINS`) are searched in log space by CMA-ES (the ``cmaes``
package) from the scenario's own, so that every controller is tuned by the same procedure.
Each candidate runs the scenario at every draw of the ``--over`` distribution (the same seeded
draws for every candidate) on the fastest engine
(the compiled batch path where it covers the set-up), and scores the worst draw (``worst``) or
the mean of the worst quarter (``tail``). A draw's cost adds the force error (RMS over the last
2 s, and the largest error after 0.5 s over 10 N), the final along-surface error (per mm) and
the normal estimate's settling time (as a fraction of the run; 2 when it never settles). The
constraints are penalties that dominate any cost: contact lost, a run that diverged or failed,
torques past the arm's limits, and, at that draw, a linearised loop
(:mod:`adaptive_contact.margins`, frozen times every second) whose contact mode has |z| above
``rho_max`` (the slow estimate modes sit just below 1 at any rate, so the bound on the decay per
period applies to the contact mode, the one the stiffness limit is about).

The search is reproducible from its seed and resumable: the optimiser's state and the history
are saved after every generation, and a run into the same folder with the same settings goes on
from there.
"""

from __future__ import annotations

import hashlib
import json
import math
import pickle
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ScenarioError

#: The tuned gains of each ``[controller] type``, in the order of the search vector (D, Gamma,
#: Gamma_n expand to their entries): the adaptive law's; the frozen law's (its adaptation gains
#: do nothing); the baselines' (adaptive_contact.controller.baselines).
GAINS = {
    "adaptive": ("alpha", "beta", "gamma", "k_f", "D", "Gamma", "Gamma_n"),
    "frozen": ("alpha", "beta", "gamma", "k_f", "D"),
    "hybrid": ("k_p", "k_d", "k_dn", "k_fp", "k_fi", "D"),
    "parallel": ("k_p", "k_d", "k_fp", "k_fi", "D"),
    "impedance": ("k_p", "k_d", "k_fi", "D"),
}
#: A gain allowed to be zero (gamma, k_f) is searched from this floor when it starts at zero.
ZERO_FLOOR = 1e-3
#: Penalties (cost units) of the constraints.
PENALTY_FAILED, PENALTY_LOST, PENALTY_RHO, PENALTY_TORQUE = 1e4, 1e3, 1e3, 1e2
#: Bounds of a search: draws per candidate, candidates.
MAX_DRAWS, MAX_BUDGET = 10_000, 1_000_000
#: Frozen times (s) of the spectral-radius constraint.
RHO_TIMES = tuple(float(t) for t in range(31))


@dataclass(frozen=True)
class Over:
    """One field of the robustness distribution: uniform (or log-uniform) on [lo, hi]."""

    field: str
    lo: float
    hi: float
    log: bool = False

    def draw(self, rng) -> float:
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.lo), math.log(self.hi))))
        return float(rng.uniform(self.lo, self.hi))


def parse_over(text: str) -> Over:
    """``field=lo..hi`` or ``field=lo..hi:log`` (e.g. ``contact.stiffness=1e3..1e6:log``)."""
    m = re.fullmatch(r"\s*([A-Za-z_][\w.]*)\s*=\s*([^.:][^:]*?)\s*\.\.\s*([^:]+?)\s*(:log)?\s*", text)
    if not m:
        raise ScenarioError(f"--over {text!r}: write field=lo..hi or field=lo..hi:log")
    try:
        lo, hi = float(m.group(2)), float(m.group(3))
    except ValueError:
        raise ScenarioError(f"--over {text!r}: lo and hi must be numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ScenarioError(f"--over {text!r}: needs finite lo < hi")
    if m.group(4) and lo <= 0:
        raise ScenarioError(f"--over {text!r}: a log range needs lo > 0")
    return Over(m.group(1), lo, hi, bool(m.group(4)))


class Tuning:
    """The search problem of a scenario: its gains, the seeded draws, the scoring."""

    def __init__(
        self,
        sc,
        overs,
        rate_hz: float | None = None,
        draws: int = 8,
        seed: int = 0,
        score: str = "worst",
        rho_max: float = 0.98,
        extends: str | None = None,
    ):
        from .scenarios.loader import check_field

        if score not in ("worst", "tail"):
            raise ScenarioError(f"score must be 'worst' or 'tail', got {score!r}")
        if not 1 <= draws <= MAX_DRAWS:
            raise ScenarioError(f"draws must be 1 to {MAX_DRAWS}, got {draws}")
        if not 0 < rho_max <= 1:
            raise ScenarioError(
                f"rho_max bounds |z| of the contact mode: it must be in (0, 1], got {rho_max}"
            )
        for o in overs:
            check_field(o.field, "--over")
        self.sc, self.overs, self.seed, self.score_kind, self.rho_max = sc, tuple(overs), seed, score, rho_max
        self.extends = extends or sc.name  # what the tuned scenario file extends
        self.rate_hz = float(rate_hz if rate_hz is not None else sc.simulation.rate_hz)
        raw = sc.model_dump(exclude_none=True)
        raw["simulation"]["mode"] = "sampled"
        raw["simulation"]["rate_hz"] = self.rate_hz
        self.raw = raw
        rng = np.random.default_rng(seed)
        # with no distribution every draw would be the scenario itself: one is enough
        self.draws = [{o.field: o.draw(rng) for o in self.overs} for _ in range(draws if overs else 1)]
        c = sc.controller
        self.names = GAINS[c.type]
        self.shape = {"D": len(c.D), "Gamma": 2, "Gamma_n": len(c.Gamma_n)}
        start = []
        for name in self.names:
            v = getattr(c, name)
            start.extend(v if isinstance(v, list) else [v])
        start = np.asarray(start, dtype=float)
        self.x0 = np.log(np.where(start > 0, start, ZERO_FLOOR))

    def gains(self, x) -> dict:
        """The [controller] values of a search vector."""
        v = np.exp(np.asarray(x, dtype=float))
        out, i = {}, 0
        for name in self.names:
            k = self.shape.get(name, 1)
            out[name] = [float(a) for a in v[i : i + k]] if name in self.shape else float(v[i])
            i += k
        return out

    def fingerprint(self) -> str:
        spec = {
            "raw": self.raw,
            "overs": [o.__dict__ for o in self.overs],
            "draws": len(self.draws),
            "seed": self.seed,
            "score": self.score_kind,
            "rho_max": self.rho_max,
        }
        return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def _scenario(self, gains: dict, draw: dict):
        from .scenarios.loader import set_fields, validate

        raw = json.loads(json.dumps(self.raw))
        raw["controller"].update(gains)
        return validate(set_fields(raw, draw), f"{self.sc.name} (tuning)")

    def evaluate(self, x) -> tuple[float, list[dict]]:
        """(score, per-draw details) of a search vector."""
        from .runner import run
        from .scenarios import build
        from .simulation import SampledData

        gains = self.gains(x)
        setups, scenarios, details = [], [], []
        for draw in self.draws:
            try:
                sc = self._scenario(gains, draw)
                setups.append(build(sc))
                scenarios.append(sc)
            except ScenarioError as exc:
                setups.append(None)
                scenarios.append(None)
                details.append({"draw": draw, "cost": PENALTY_FAILED, "why": str(exc)})
                continue
            details.append({"draw": draw})
        live = [(s, sc) for s, sc in zip(setups, scenarios, strict=True) if s is not None]
        limits = [_torque_limits(s, sc) for s, sc in live]
        # per-joint limits that differ need each joint's peak, which only the time series has
        record = any(lim is not None and np.ptp(lim) > 0 for lim in limits)
        runs = (
            run([s for s, _ in live], SampledData(self.rate_hz), engine="auto", record=record) if live else []
        )
        done = iter(zip(runs, limits, strict=True))
        for i, (setup, sc) in enumerate(zip(setups, scenarios, strict=True)):
            if setup is None:
                continue
            details[i].update(self._cost(*next(done), sc))
        costs = np.array([d["cost"] for d in details])
        if self.score_kind == "worst":
            score = float(np.max(costs))
        else:
            q = max(1, int(np.ceil(0.25 * costs.size)))
            score = float(np.mean(np.sort(costs)[-q:]))
        return score, details

    def _cost(self, record, limits, sc) -> dict:
        from . import margins

        m = record.metrics
        if not m or record.outcome.value in ("failed", "invalid", "diverged"):
            return {"cost": PENALTY_FAILED, "why": record.reason or record.outcome.value}
        dur = float(m["duration_s"])
        normal = m["normal_settling_time_1deg_s"]
        cost = (
            float(m["rms_force_error_last_2s_N"])
            + float(m["max_abs_force_error_after_0p5s_N"]) / 10.0
            + float(m["final_abs_tangential_error_m"]) / 1e-3
            + (2.0 if normal is None else float(normal) / dur)
        )
        why = []
        if m["contact_lost"]:
            cost += PENALTY_LOST
            why.append("contact lost")
        if limits is not None:
            if record.result is not None:
                peaks = np.max(np.abs(record.result.u), axis=0)
            else:  # equal limits: the peak over every joint is enough
                peaks = np.full(limits.size, float(m["max_abs_torque_Nm"]))
            excess = float(np.max(peaks / limits)) - 1.0
            if excess > 0:
                cost += PENALTY_TORQUE * (1.0 + excess)
                why.append("torque past the limit")
        try:
            rho, contact = margins.radii_at_stiffness(sc, sc.contact.stiffness, self.rate_hz, times=RHO_TIMES)
        except ScenarioError:
            rho = contact = float("inf")
        if not contact <= self.rho_max:
            cost += PENALTY_RHO * (1.0 + min(contact - self.rho_max, 1.0))
            why.append(f"contact mode |z| {contact:.4f} > {self.rho_max}")
        return {"cost": float(cost), "rho": float(rho), "contact_z": float(contact), "why": "; ".join(why)}


def _torque_limits(setup, sc) -> np.ndarray | None:
    """Each driven joint's torque limit (N m or N): ``[actuators] tau_max``, else the URDF's
    effort limits, else None."""
    from .robots.base import effort_limit

    n = setup.robot.n_joints
    if sc.actuators is not None:
        t = sc.actuators.tau_max
        return np.asarray(t if isinstance(t, list) else [t] * n, dtype=float)
    limits = effort_limit(setup.robot).get("effort_limit")
    return None if limits is None else np.asarray(limits, dtype=float)


def tune(tuning: Tuning, out: Path, budget: int = 60, sigma: float = 0.3, progress=None) -> dict:
    """Run CMA-ES for ``budget`` candidate evaluations (resuming from ``out``/state.pkl when it
    holds the same search), write the results to ``out`` and return a summary."""
    from cmaes import CMA

    if not 1 <= budget <= MAX_BUDGET:
        raise ScenarioError(f"budget must be 1 to {MAX_BUDGET} candidate evaluations, got {budget}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    state_file = out / "state.pkl"
    fp = tuning.fingerprint()
    state = None
    if state_file.exists():
        with open(state_file, "rb") as fh:
            state = pickle.load(fh)
        if state.get("fingerprint") != fp:
            raise ScenarioError(
                f"{out} holds a different tuning (other scenario, draws, seed or score); use another --out"
            )
    if state is None:
        before, before_details = tuning.evaluate(tuning.x0)
        bounds = np.column_stack([tuning.x0 - 4.0, tuning.x0 + 4.0])
        opt = CMA(mean=tuning.x0.copy(), sigma=sigma, bounds=bounds, seed=tuning.seed)
        state = {
            "fingerprint": fp,
            "opt": opt,
            "history": [],
            "best": (before, tuning.x0.tolist()),
            "before": (before, before_details),
            "evaluations": 0,
        }
    opt = state["opt"]
    if progress is not None:
        progress(state["evaluations"], budget)
    while state["evaluations"] + opt.population_size <= budget:
        gen = opt.generation
        solutions = []
        for j in range(opt.population_size):
            x = opt.ask()
            score, _ = tuning.evaluate(x)
            solutions.append((x, score))
            state["history"].append(
                {"generation": gen, "candidate": j, "score": score, **_flat(tuning.gains(x))}
            )
            if score < state["best"][0]:
                state["best"] = (score, x.tolist())
            state["evaluations"] += 1
            if progress is not None:
                progress(state["evaluations"], budget)
        opt.tell(solutions)
        _save(state, state_file)
    _save(state, state_file)
    return _write_results(tuning, state, out)


def _flat(gains: dict) -> dict:
    flat = {}
    for k, v in gains.items():
        if isinstance(v, list):
            flat.update({f"{k}.{i}": a for i, a in enumerate(v)})
        else:
            flat[k] = v
    return flat


def _save(state, path: Path):
    from .outdir import replacing

    with replacing(path, sync=True) as tmp, open(tmp, "wb") as fh:
        pickle.dump(state, fh)


def _write_results(tuning: Tuning, state: dict, out: Path) -> dict:
    import csv

    import tomli_w

    from .outdir import replacing, write_text

    best_score, best_x = state["best"]
    gains = tuning.gains(best_x)
    after, after_details = tuning.evaluate(best_x)
    before, before_details = state["before"]
    sc = tuning.sc
    toml = {
        "extends": tuning.extends,
        "name": f"{sc.name}-tuned",
        "description": f"{sc.name} with gains tuned by CMA-ES "
        + (
            "over "
            + ", ".join(f"{o.field} in [{o.lo:g}, {o.hi:g}]{' (log)' if o.log else ''}" for o in overs)
            if (overs := tuning.overs)
            else "on the scenario alone"
        ),
        # the whole table: the tuned file reads alone, whatever the parent's gains
        "controller": {**sc.controller.model_dump(exclude_none=True), **gains},
        "simulation": {"mode": "sampled", "rate_hz": tuning.rate_hz},
    }
    write_text(out / "tuned.toml", tomli_w.dumps(toml))
    rows = state["history"]
    if rows:
        with replacing(out / "history.csv") as tmp, open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    summary = {
        "scenario": sc.name,
        "rate_hz": tuning.rate_hz,
        "over": [o.__dict__ for o in tuning.overs],
        "draws": tuning.draws,
        "seed": tuning.seed,
        "score": tuning.score_kind,
        "evaluations": state["evaluations"],
        "score_before": before,
        "score_after": after,
        "gains_before": tuning.gains(tuning.x0),
        "gains_after": gains,
        "before": before_details,
        "after": after_details,
    }
    write_text(out / "summary.json", json.dumps(summary, indent=2, default=float))
    _before_after_figure(out / "before_after.png", tuning, before_details, after_details)
    return summary


def _before_after_figure(path, tuning, before, after):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .outdir import replacing

    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    if not tuning.overs:  # the scenario alone: one cost each
        costs = [before[0]["cost"], after[0]["cost"]]
        ax.bar(["scenario's gains", "tuned gains"], costs, color=["tab:gray", "tab:blue"])
        for i, c in enumerate(costs):
            ax.annotate(f"{c:.3g}", (i, c), ha="center", va="bottom")
        ax.set(yscale="log", ylabel="cost (penalties >= 100)")
        ax.set_title(f"{tuning.sc.name}: cost before and after tuning")
        with replacing(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
        plt.close(fig)
        return
    field = tuning.overs[0]
    x = np.array([d["draw"][field.field] for d in before])
    order = np.argsort(x)
    for details, label, style in ((before, "scenario's gains", "o--"), (after, "tuned gains", "s-")):
        c = np.array([d["cost"] for d in details])
        ax.plot(x[order], c[order], style, label=label)
    ax.set(yscale="log", xlabel=field.field, ylabel="cost of the draw (penalties >= 100)")
    if field.log:
        ax.set_xscale("log")
    ax.set_title(f"{tuning.sc.name}: cost per draw before and after tuning ({tuning.score_kind} case scored)")
    ax.legend()
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
