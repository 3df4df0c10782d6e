"""Confirm the predicted stiffness limits of the sampled loop by long runs (docs/robustness.md).

For the paper's gains at 500 Hz, 1 kHz and 2 kHz, on the paper scenario and on the same set-up
with constant references (an equilibrium, where the frozen-time analysis is exact), this
predicts the stiffness limit (``margins.stiffness_limit``), runs 20 s at 0.9x, 1.1x and 1.5x of
it (k_s_hat(0) = 0.95 k_s, compiled engine), and fits the growth rate of the force error's
envelope: the slope of log max|f - f_d| over 1-s windows from t = 2 s to the end of the run or
to the first window that reaches contact loss. Prints a Markdown table.

    .venv/bin/python tools/stability_confirmation.py
"""

from __future__ import annotations

import warnings

import numpy as np

from adaptive_contact import SampledData, build, load_scenario, margins, run

CONSTANT = {
    "reference.force": {"type": "constant", "value": 9.0},
    "reference.position": {"type": "constant", "value": [0.3915, 0.2001]},
}


def envelope_rate(res) -> tuple[float, float]:
    """(slope of log envelope in 1/s, last window's envelope in N) over t >= 2 s."""
    t, e = res.t, np.abs(res.f - res.f_d)
    starts = np.arange(2.0, t[-1] - 1.0 + 1e-9, 1.0)
    env = []
    for a in starts:
        w = (t >= a) & (t < a + 1.0)
        env.append(np.max(e[w]))
        if np.any(res.f[w] <= 0):
            break
    env = np.array(env)
    if env.size < 2:
        return float("nan"), float(env[-1]) if env.size else float("nan")
    slope = np.polyfit(starts[: env.size], np.log(np.maximum(env, 1e-300)), 1)[0]
    return float(slope), float(env[-1])


def main():
    warnings.simplefilter("ignore")
    rows = []
    for label, extra in (("paper", {}), ("paper, constant references", CONSTANT)):
        for rate in (500.0, 1000.0, 2000.0):
            base = load_scenario("paper", {"simulation.mode": "sampled", "simulation.rate_hz": rate, **extra})
            limit = margins.stiffness_limit(base, rate)
            for factor in (0.9, 1.1, 1.5):
                k = factor * limit
                sc = load_scenario(
                    "paper",
                    {
                        "simulation.mode": "sampled",
                        "simulation.rate_hz": rate,
                        "simulation.duration": 20.0,
                        "contact.stiffness": k,
                        "estimates.stiffness": 0.95 * k,
                        **extra,
                    },
                )
                setup = build(sc)
                rho = margins.rho_at_stiffness(sc, k, rate)
                record = run(setup, SampledData(rate), engine="auto")
                slope, last = envelope_rate(record.result)
                lost = record.metrics["contact_lost_at_s"]
                rows.append((label, rate, limit, factor, k, rho, slope, last, record.outcome.value, lost))
    header = ("set-up", "rate", "predicted limit", "k_s / limit", "rho", "envelope slope (1/s)")
    header += ("last envelope (N)", "outcome", "contact lost at")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for label, rate, limit, factor, _k, rho, slope, last, outcome, lost in rows:
        cells = (label, f"{rate:g} Hz", f"{limit:.3g} N/m", f"{factor:g}", f"{rho:.4f}")
        cells += ("-" if np.isnan(slope) else f"{slope:+.2f}", f"{last:.2g}", outcome)
        cells += ("-" if lost is None else f"{lost:.2f} s",)
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
