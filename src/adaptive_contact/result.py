"""The result of a simulation: time series and what is needed to read them. Metrics, figures and
files read only this object."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .outcome import Outcome
from .outdir import replacing, write_text

SERIES = (
    "t",
    "q",
    "qd",
    "p",
    "f",
    "f_d",
    "p_d",
    "e_tan",
    "theta_hat",
    "n_hat",
    "delta_F",
    "u",
    "V",
    "W",
    "n_s",
    "theta",
    "status",
)


@dataclass
class SimulationResult:
    """Sampled time series of one closed-loop run (SI units; T samples).

    t (T,) s; q, qd (T, n); p (T, m) rigid-tip position; f, f_d (T,) N; p_d (T, m);
    e_tan (T,) position error along the surface (signed o^T dp for d = 2, ||Q_s dp|| for d = 3);
    theta_hat (T, 2); n_hat (T, d); delta_F (T,); u (T, n) N m; V, W (T,) from eqs (29), (30)
    using the true parameters; n_s (T, d) and theta (T, 2) the true values; status (T,) int
    codes of :mod:`adaptive_contact.controller.safety` (0 = adapting, the nominal state);
    W_int (T,) the running integral of W where the ODE integrated it (continuous mode), else None;
    f_measured (T,) the sensor reading where a sensor model is present.

    ``stop_reason`` is empty when the run reached its duration, else one line saying why it
    stopped early ("diverged: ...", "singular: ...", "solver failed: ..."); the series then hold
    everything computed before the stop. ``outcome`` and ``reason`` are the run's
    :class:`~adaptive_contact.outcome.Outcome`, judged from the series by
    :func:`~adaptive_contact.compute_metrics` with the default criteria.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    p: np.ndarray
    f: np.ndarray
    f_d: np.ndarray
    p_d: np.ndarray
    e_tan: np.ndarray
    theta_hat: np.ndarray
    n_hat: np.ndarray
    delta_F: np.ndarray
    u: np.ndarray
    V: np.ndarray
    W: np.ndarray
    n_s: np.ndarray
    theta: np.ndarray
    status: np.ndarray
    W_int: np.ndarray | None = None
    f_measured: np.ndarray | None = None
    mode: str = "continuous"
    rate_hz: float | None = None
    duration: float = 0.0
    stop_reason: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def n_joints(self) -> int:
        return self.q.shape[1]

    @property
    def position_dim(self) -> int:
        return self.n_hat.shape[1]

    @property
    def completed(self) -> bool:
        """The run reached its duration (it may still have lost contact or not converged)."""
        return not self.stop_reason

    @property
    def outcome(self) -> Outcome:
        """How the run ended, judged with the default criteria (see :mod:`adaptive_contact.outcome`)."""
        return self._judged()[0]

    @property
    def reason(self) -> str:
        """One line saying why the run ended as :attr:`outcome` says ("" when converged)."""
        return self._judged()[1]

    def _judged(self) -> tuple[Outcome, str]:
        from .metrics import compute_metrics

        m = compute_metrics(self)
        return m["outcome"], m["reason"]

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns, as written to timeseries.csv."""
        cols: dict[str, np.ndarray] = {"t": self.t, "f": self.f, "f_d": self.f_d}
        if self.f_measured is not None:
            cols["f_meas"] = self.f_measured
        cols["e_tan"] = self.e_tan
        for i in range(self.position_dim):
            cols[f"nhat_{i + 1}"] = self.n_hat[:, i]
        for i in range(self.position_dim):
            cols[f"ns_{i + 1}"] = self.n_s[:, i]
        cols["theta0_hat"] = self.theta_hat[:, 0]
        cols["theta1_hat"] = self.theta_hat[:, 1]
        cols["theta0"] = self.theta[:, 0]
        cols["theta1"] = self.theta[:, 1]
        cols["delta_F"] = self.delta_F
        for name, arr in (("q", self.q), ("qd", self.qd), ("u", self.u)):
            for i in range(arr.shape[1]):
                cols[f"{name}_{i + 1}"] = arr[:, i]
        for name, arr in (("p", self.p), ("pd", self.p_d)):
            for i in range(arr.shape[1]):
                cols[f"{name}_{i + 1}"] = arr[:, i]
        cols["V"] = self.V
        cols["W"] = self.W
        if self.W_int is not None:
            cols["W_int"] = self.W_int
        cols["status"] = self.status
        return cols

    def to_pandas(self):
        """The columns of :meth:`columns` as a pandas DataFrame, one row per sample: floats, and
        ``status`` (the supervisor's state code of :mod:`adaptive_contact.controller.safety`) as
        int8."""
        import pandas as pd

        df = pd.DataFrame({k: np.asarray(v, dtype=float) for k, v in self.columns().items()})
        df["status"] = df["status"].astype("int8")
        return df

    def to_parquet(self, path: str | Path) -> Path:
        """The time series as Parquet (zstd), the types of :meth:`to_pandas` kept."""
        path = Path(path)
        with replacing(path) as tmp:
            self.to_pandas().to_parquet(tmp, compression="zstd", index=False)
        return path

    def to_csv(self, path: str | Path) -> Path:
        path = Path(path)
        cols = self.columns()
        data = np.column_stack([np.asarray(v, dtype=float) for v in cols.values()])
        with replacing(path) as tmp:
            np.savetxt(tmp, data, delimiter=",", header=",".join(cols), comments="", fmt="%.10g")
        return path

    def summary(self) -> dict:
        return {
            "mode": self.mode,
            "rate_hz": self.rate_hz,
            "duration_s": self.duration,
            "samples": int(self.t.size),
            "outcome": str(self.outcome),
            "reason": self.reason,
            "stop_reason": self.stop_reason,
            **self.meta,
        }

    def write_meta(self, path: str | Path) -> Path:
        return write_text(path, json.dumps(self.summary(), indent=2, default=str))


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a timeseries.csv back as named columns."""
    path = Path(path)
    with path.open() as fh:
        names = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {n: data[:, i] for i, n in enumerate(names)}


def _stack(cols: dict, name: str) -> np.ndarray:
    """The (T, k) block of the columns name_1 .. name_k (as :meth:`SimulationResult.columns`)."""
    parts = []
    while f"{name}_{len(parts) + 1}" in cols:
        parts.append(np.asarray(cols[f"{name}_{len(parts) + 1}"], dtype=float))
    return np.column_stack(parts)


def read_run(folder: str | Path) -> SimulationResult:
    """The SimulationResult written into ``folder`` by ``adaptive-contact run`` (its
    timeseries.csv or timeseries.parquet, and run.json). A CSV keeps 10 significant digits, a
    Parquet file every bit."""
    folder = Path(folder)
    if (folder / "timeseries.parquet").is_file():
        import pandas as pd

        cols = {k: v.to_numpy() for k, v in pd.read_parquet(folder / "timeseries.parquet").items()}
    elif (folder / "timeseries.csv").is_file():
        cols = read_csv(folder / "timeseries.csv")
    else:
        raise FileNotFoundError(f"{folder} holds no timeseries.csv or timeseries.parquet of a run")
    info = json.loads((folder / "run.json").read_text()) if (folder / "run.json").is_file() else {}
    known = {"mode", "rate_hz", "duration_s", "samples", "outcome", "reason", "stop_reason", "provenance"}
    return SimulationResult(
        t=np.asarray(cols["t"], dtype=float),
        q=_stack(cols, "q"),
        qd=_stack(cols, "qd"),
        p=_stack(cols, "p"),
        f=np.asarray(cols["f"], dtype=float),
        f_d=np.asarray(cols["f_d"], dtype=float),
        p_d=_stack(cols, "pd"),
        e_tan=np.asarray(cols["e_tan"], dtype=float),
        theta_hat=np.column_stack([cols["theta0_hat"], cols["theta1_hat"]]).astype(float),
        n_hat=_stack(cols, "nhat"),
        delta_F=np.asarray(cols["delta_F"], dtype=float),
        u=_stack(cols, "u"),
        V=np.asarray(cols["V"], dtype=float),
        W=np.asarray(cols["W"], dtype=float),
        n_s=_stack(cols, "ns"),
        theta=np.column_stack([cols["theta0"], cols["theta1"]]).astype(float),
        status=np.asarray(cols["status"], dtype=float),
        W_int=np.asarray(cols["W_int"], dtype=float) if "W_int" in cols else None,
        f_measured=np.asarray(cols["f_meas"], dtype=float) if "f_meas" in cols else None,
        mode=info.get("mode", "sampled"),
        rate_hz=info.get("rate_hz"),
        duration=float(info.get("duration_s", cols["t"][-1])),
        stop_reason=info.get("stop_reason", ""),
        meta={k: v for k, v in info.items() if k not in known},
    )
