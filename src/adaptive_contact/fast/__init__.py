"""The compiled fast path: the sampled-data closed loop of the analytic robots in numba.

It runs what ``Setup.simulate(SampledData(...))`` runs (the readable reference path,
``simulation._simulate_sampled``), with the same controller kernels inlined, and returns the
same :class:`~adaptive_contact.SimulationResult`::

    import adaptive_contact as ac
    from adaptive_contact.fast import run_fast, run_fast_batch

    setup = ac.build(ac.load_scenario("paper"))
    result = run_fast(setup, ac.SampledData(1000.0))           # one run, every sample
    records = ac.run([setup] * 100, ac.SampledData(), engine="lanes", record=False)

* :func:`compiled_records` -- the engines ``compiled`` and ``lanes`` of
  :func:`adaptive_contact.run`: many runs in parallel over the cores (threads; the compiled
  loops release the GIL), one :class:`~adaptive_contact.runner.RunRecord` each, with metrics
  computed on the fly (the keys of :func:`~adaptive_contact.compute_metrics`) or full results;
  the vectorised loop of :mod:`.lanes` runs many set-ups side by side in SIMD lanes.
* :func:`run_fast` -- one run, every sample (or every ``record``-th), as a SimulationResult.
* :func:`run_fast_batch` -- ``adaptive_contact.run`` on the compiled engines.
* :class:`FastController` -- one compiled controller step called from Python, for a real loop.

Compiled code is cached on disk (numba ``cache=True``; the cache also tracks the kernel modules
the loop inlines, see :mod:`._cache`), so only the first process ever pays the compilation.
Supported set-ups: see :mod:`.problem`; others raise :class:`FastUnsupported`.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import warnings
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..controller.adaptive import singular_reason
from ..controller.safety import STATUS_NAMES
from ..errors import SimulationError, SingularityError
from ..metrics import settled_or_null, stiffness_report
from ..outcome import with_outcome
from ..result import SimulationResult
from ..simulation import DIVERGENCE_SPEED
from . import layout as L
from .problem import FastProblem, FastUnsupported, compile_setup, compile_setups

__all__ = [
    "FastController",
    "FastProblem",
    "FastUnsupported",
    "WARM_UP_PARTS",
    "compile_setup",
    "compile_setups",
    "compiled_records",
    "default_threads",
    "run_fast",
    "run_fast_batch",
    "warm_up",
]


def _loop():
    from . import loop  # imported on first use: plain `import adaptive_contact` stays light

    return loop


# Signatures of the compiled entry points (one each: every call passes these types).
_SIGNATURES = {
    "run_one": "void(float64[::1], float64[:, ::1], int64, float64[::1], float64[::1], float64[::1])",
    "controller_step": (
        "int64(float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], "
        "float64, float64, float64[::1])"
    ),
    "scratch_size": "int64(int64, int64, int64)",
}


def _entry(name: str):
    """The compiled entry point ``name``, loaded from numba's cache (or compiled, the first time
    ever) on first use. Inlining the kernels makes numba's pedantic IR checks warn; the result is
    pinned by the agreement tests, so those warnings are silenced here."""
    fn = getattr(_loop(), name)
    if not fn.signatures:
        from numba.core.errors import NumbaIRAssumptionWarning

        with _ENTRY_LOCK:  # threads that get here together (warnings' filters are global)
            if not fn.signatures:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", NumbaIRAssumptionWarning)
                    fn.compile(_SIGNATURES[name])
    return fn


_ENTRY_LOCK = threading.Lock()


def _stop_reason(prob: FastProblem, info: np.ndarray) -> str:
    """The SimulationResult's ``stop_reason`` from the loop's stop code ("" when it completed)."""
    code = int(info[L.I_OUTCOME])
    t = float(info[L.I_T_STOP])
    if code == L.OUT_SINGULAR:
        q = info[L.I_Q : L.I_Q + prob.n]
        jm = float(info[L.I_JM])
        return "singular: " + singular_reason(t, q, jm)
    if code == L.OUT_DIVERGED:
        return f"diverged: joint state became non-finite or faster than {DIVERGENCE_SPEED:g} at t = {t:.4f} s"
    return ""


def _result(prob: FastProblem, rec: np.ndarray, info: np.ndarray) -> SimulationResult:
    """A SimulationResult from the recorded columns rec (ncols, T), as simulation._Recorder
    builds it. The series are views of rec: (T,) contiguous, (T, k) its transposed blocks."""
    stop = _stop_reason(prob, info)
    if rec.shape[1] == 0:
        raise SimulationError("the simulation stopped before its first sample: " + stop)
    # The record row's table names the SimulationResult's series: a (1,) column is (T,), a
    # wider one (T, k), both views of rec.
    offsets = L.columns(prob.n, prob.m, prob.d)
    series = {}
    for (name, shape), c, end in zip(L.COLUMNS, offsets[:-1], offsets[1:], strict=True):
        series[name] = rec[c] if shape == (1,) else rec[c:end].T
    if not prob.sensed:
        series["f_measured"] = None
    return SimulationResult(
        **series,
        W_int=None,
        mode="sampled",
        rate_hz=prob.rate_hz,
        duration=prob.duration,
        stop_reason=stop,
        meta=dict(prob.meta),
    )


def _metrics(prob: FastProblem, met: np.ndarray, info: np.ndarray, criteria=None) -> dict:
    """The dict of :func:`~adaptive_contact.compute_metrics` from the online accumulators, with
    the outcome judged against ``criteria`` (whose force window the problem was built with)."""
    stop = _stop_reason(prob, info)
    met = met.tolist()  # Python floats: one conversion, not one per entry read
    k = int(met[L.MT_SAMPLES])
    if k == 0:
        raise SimulationError("the simulation stopped before its first sample: " + stop)
    out = {"outcome": None, "reason": "", "stop_reason": stop, "mode": "sampled", "rate_hz": prob.rate_hz}
    V_max = float(met[L.MT_MAX_ABS_V])
    tol = 1e-9 * (1.0 if met[L.MT_V_NAN] else max(1.0, V_max))
    max_dV = float(met[L.MT_MAX_DV]) if k > 1 else -np.inf
    dv_nan = bool(met[L.MT_DV_NAN])
    out.update(
        {
            "duration_s": float(met[L.MT_T_LAST]),
            "force_settling_time_s": float(met[L.MT_FORCE_SETTLE]),
            "tangential_settling_time_s": float(met[L.MT_TAN_SETTLE]),
            "normal_settling_time_1deg_s": float(met[L.MT_NORMAL_SETTLE]),
            "final_normal_angle_error_deg": float(met[L.MT_ANG_LAST]),
            "initial_normal_angle_error_deg": float(met[L.MT_ANG_FIRST]),
            "max_force_overshoot_N": float(max(0.0, met[L.MT_MAX_DF])),
            "max_abs_force_error_after_0p5s_N": float(met[L.MT_MAX_ABS_DF_05]),
            "final_abs_tangential_error_m": float(abs(met[L.MT_ETAN_LAST])),
            "rms_force_error_last_2s_N": float(met[L.MT_RMS_LAST2]),
            "contact_lost": bool(met[L.MT_CONTACT_LOST]),
            "min_force_N": float(met[L.MT_MIN_F]),
            "V_initial": float(met[L.MT_V_FIRST]),
            "V_final": float(met[L.MT_V_LAST]),
            "V_non_increasing": bool(not dv_nan and max_dV <= tol),
            "max_V_increase": 0.0 if dv_nan else float(max(0.0, max_dV)),
            "max_abs_torque_Nm": float(met[L.MT_MAX_ABS_U]),
            "non_finite_torques": int(met[L.MT_NONFINITE_U]),
            "final_theta0_hat": float(met[L.MT_TH0_LAST]),
            "final_theta1_hat": float(met[L.MT_TH1_LAST]),
        }
    )
    counts = met[L.MT_STATUS : L.MT_STATUS + L.N_STATUS + 1]
    out["status_counts"] = {
        STATUS_NAMES.get(c, "other"): int(counts[c]) for c in range(L.N_STATUS + 1) if counts[c] > 0
    }
    out["fault_samples"] = int(counts[5])
    out["max_estimated_stiffness"] = float(met[L.MT_MAX_KHAT])
    out.update(stiffness_report(out["max_estimated_stiffness"], prob.meta))
    if prob.sensed:
        out["non_finite_force_readings"] = int(met[L.MT_NONFINITE_FMEAS])
    lost_t = float(met[L.MT_FIRST_LOST_T])
    out.update(
        samples=k,
        finite_series=not met[L.MT_NONFINITE_SERIES],
        contact_lost_at_s=None if math.isnan(lost_t) else lost_t,
        force_window_s=float(prob.vector[L.H_FORCE_WINDOW]),
        max_rel_force_error_window=float(met[L.MT_MAX_REL_WINDOW]),
        normal_angle_error_window_max_deg=float(met[L.MT_ANG_WIN_MAX]),
        normal_angle_error_window_rms_deg=float(met[L.MT_ANG_WIN_RMS]),
        tangential_error_window_max_m=float(met[L.MT_ETAN_WIN_MAX]),
        tangential_error_window_rms_m=float(met[L.MT_ETAN_WIN_RMS]),
    )
    return with_outcome(settled_or_null(out), criteria)


def run_fast(setup, mode=None, record: int = 1) -> SimulationResult:
    """``setup`` run by the compiled loop: the SimulationResult of ``setup.simulate(mode)``.

    mode: a :class:`~adaptive_contact.SampledData` (default: the setup's own mode, which must be
    sampled). record: keep every ``record``-th sample (1: all, as the reference path).
    Raises FastUnsupported for set-ups the loop does not implement, and the error of a run
    that could not be computed. ``adaptive_contact.run(setup, engine="compiled")`` with
    ``record=1``.
    """
    if not int(record) >= 1:
        raise ValueError(f"record must be a positive sample stride, got {record}")
    if int(record) > 1:  # a decimated result: the loop records every record-th sample only
        return _run_prepared(compile_setup(setup, mode), int(record))
    from ..runner import run

    return run(setup, mode, engine="compiled").raise_error().result


# run_one's MuJoCo vector for a run on the analytic plant (_mjcalls.MJ_LEN entries only with
# stride MUJOCO).
_NO_MUJOCO = np.zeros(0)


def _run_prepared(prob: FastProblem, stride: int, criteria=None):
    rows = prob.max_samples // stride + 1 if stride else 0
    rec = np.empty((prob.ncols, rows))
    met = np.empty(L.N_METRICS)
    info = np.empty(L.info_len(prob.n))
    _entry("run_one")(prob.vector, rec, stride, met, info, _NO_MUJOCO)  # releases the GIL (nogil)
    if stride:
        return _result(prob, rec[:, : int(info[L.I_ROWS])], info)
    return _metrics(prob, met, info, criteria)


def default_threads() -> int:
    """Threads of the compiled batch engines: NUMBA_NUM_THREADS if set, else every core."""
    import numba

    return max(1, int(numba.config.NUMBA_NUM_THREADS or os.cpu_count() or 1))


def run_fast_batch(
    setups: Sequence,
    record: bool = False,
    mode=None,
    threads: int | None = None,
    criteria=None,
    vectorize: bool = True,
) -> list:
    """Many set-ups on the compiled engines: one :class:`~adaptive_contact.runner.RunRecord`
    each, as ``adaptive_contact.run(setups, mode, engine="lanes" if vectorize else
    "compiled", record=record, criteria=criteria, threads=threads)``."""
    from ..runner import run

    engine = "lanes" if vectorize and not record else "compiled"
    return run(list(setups), mode, engine=engine, record=record, criteria=criteria, threads=threads)


def _on_mujoco(setup) -> bool:
    """Whether the set-up's plant is a bare MujocoPlant (the module is loaded once one exists)."""
    module = sys.modules.get("adaptive_contact.plants.mujoco_plant")
    return module is not None and isinstance(setup.plant, module.MujocoPlant)


def _mujoco_record(setup, mode, record: bool, criteria):
    from ..metrics import compute_metrics
    from ..runner import RunRecord
    from .mujoco_loop import simulate_mujoco

    try:
        res = simulate_mujoco(setup, mode)
    except Exception as exc:  # FastUnsupported: auto falls back to the readable path
        return RunRecord.from_error(exc, "compiled")
    if record:
        return RunRecord.from_result(res, "compiled", criteria)
    return RunRecord.from_metrics(compute_metrics(res, criteria), None, "compiled")


def compiled_records(
    setups: Sequence,
    mode=None,
    record: bool = False,
    criteria=None,
    *,
    vectorize: bool = True,
    threads: int | None = None,
) -> list:
    """The compiled engines of :func:`adaptive_contact.run`: one RunRecord per set-up, in order,
    computed in parallel over ``threads`` Python threads (default :func:`default_threads`), the
    compiled loops releasing the GIL.

    record=False: the metrics computed on the fly, no trajectory; set-ups the vectorised loop
    covers (:func:`.blocks.lane_support`) run there, LANES runs side by side in SIMD lanes, when
    ``vectorize``; the others one by one in the per-run loop. record=True: the full
    SimulationResult from the per-run loop. A set-up neither loop runs is a failed record whose
    error is the :class:`FastUnsupported` saying why; one bad run never stops the batch.
    Vectorising over several threads, the set-ups are compiled LANES x threads at a time and
    each block is handed to the threads once it is full, so the first blocks run while the rest
    of the batch is compiled.
    """
    from ..runner import RunRecord

    stride = 1 if record else 0
    window = 1.0 if criteria is None else float(criteria.force_window_s)
    out: list = [None] * len(setups)

    def failed(i, exc):
        out[i] = RunRecord.from_error(exc, "compiled")

    probs: dict[int, FastProblem] = {}
    analytic = []
    for i, setup in enumerate(setups):
        if _on_mujoco(setup):  # the MuJoCo plant under the compiled controller step, one by one
            out[i] = _mujoco_record(setup, mode, record, criteria)
        else:
            analytic.append(i)

    def one(i):
        try:
            res = _run_prepared(probs[i], stride, criteria)
            if stride:
                out[i] = RunRecord.from_result(res, "compiled", criteria)
            else:
                out[i] = RunRecord.from_metrics(res, None, "compiled")
        except Exception as exc:
            failed(i, exc)

    def block(idx):
        try:
            ran = lane_blocks.run_lanes([probs[i] for i in idx])
            done = [_metrics(probs[i], met, info, criteria) for i, (met, info) in zip(idx, ran, strict=True)]
        except Exception:  # one run's error (e.g. f_d = 0 in the force window) is that run's only:
            for i in idx:  # the block's runs go through the per-run loop, which isolates it
                one(i)
            return
        for i, m in zip(idx, done, strict=True):
            out[i] = RunRecord.from_metrics(m, None, "lanes")

    vectorize = stride == 0 and vectorize and bool(analytic)
    if vectorize:
        from . import blocks as lane_blocks

        planner = lane_blocks.Planner()
    n_threads = default_threads() if threads is None else max(1, int(threads))
    # Vectorising over threads, the set-ups are compiled a chunk at a time and each full block
    # is handed on once planned, so that the threads run the first blocks while the rest is
    # being compiled.
    chunk = lane_blocks.LANES * n_threads if vectorize and n_threads > 1 else max(1, len(analytic))
    with _Tasks(n_threads) as tasks:
        for at in range(0, len(analytic), chunk):
            part = analytic[at : at + chunk]
            compiled = []
            for i, prob in zip(part, compile_setups([setups[i] for i in part], mode, window), strict=True):
                if isinstance(prob, Exception):  # a set-up's failure is its record's, not the batch's
                    failed(i, prob)
                else:
                    probs[i] = prob
                    compiled.append(i)
            if vectorize:
                ready, singles = planner.add([(i, probs[i]) for i in compiled])
            else:
                ready, singles = [], compiled
            tasks.blocks(block, ready, probs)
            tasks.singles(one, singles)
        if vectorize:
            closing = planner.close()
            tasks.blocks(block, closing, probs)
    return out


class _Tasks:
    """The block and per-run tasks of :func:`compiled_records`, run over ``n`` Python threads
    as they are handed in. The first task waits for a second before a pool starts, so a lone
    task (a single run, one block) runs in the caller's thread, as do all of them with n = 1.
    Each compiled loop a task needs is loaded before the task is handed on (a block that falls
    back to the per-run loop loads it under :func:`_entry`'s lock). Leaving on an error, the
    tasks not yet started are dropped."""

    def __init__(self, n: int) -> None:
        self._n = n
        self._pool: ThreadPoolExecutor | None = None
        self._held: list = []  # the first task, until a second one says a pool is worth it
        self._futures: list = []
        self._keys: set = set()

    def __enter__(self) -> _Tasks:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self._held.clear()
            if self._pool is not None:
                self._pool.shutdown(cancel_futures=True)
            return
        for fn, arg in self._held:
            fn(arg)
        if self._pool is not None:
            try:
                for f in self._futures:
                    f.result()
            finally:
                self._pool.shutdown(cancel_futures=True)

    def _submit(self, fn, arg) -> None:
        if self._n == 1:
            fn(arg)
        elif self._pool is None and not self._held:
            self._held.append((fn, arg))
        else:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=self._n)
                self._futures = [self._pool.submit(*task) for task in self._held]
                self._held.clear()
            self._futures.append(self._pool.submit(fn, arg))

    def blocks(self, fn, blocks, probs) -> None:
        """fn(block) for each block (a list of indices into ``probs``, the problems)."""
        if not blocks:
            return
        from . import blocks as lane_blocks

        keys = {lane_blocks.block_key(probs[idx[0]]) for idx in blocks} - self._keys
        try:
            lane_blocks.warm_up_keys(keys)
            self._keys |= keys
        except Exception:  # a loop that does not load: each block's own try (fn) sends its
            pass  # runs to the per-run loop
        for idx in blocks:
            self._submit(fn, idx)

    def singles(self, fn, indices) -> None:
        """fn(i) for each index of a run for the per-run loop."""
        if indices:
            _entry("run_one")  # (a dict lookup once it is loaded)
        for i in indices:
            self._submit(fn, i)


class FastController:
    """The set-up's controller (plain or supervised) as one compiled step callable from Python,
    for a real loop at the set-up's rate: ``tau = ctrl.step(q, qd, f, t)``.

    The estimates (and the supervisor's memory) live in :attr:`state`, a flat array
    (theta_hat (2), n_hat (d), delta_F, supervisor memory) that can be copied to checkpoint and
    assigned back; :meth:`reset` returns to the set-up's initial estimates. Inputs: q, qd (n,)
    float64 arrays, the measured force magnitude f (N) and the time t (s). Raises
    SingularityError as AdaptiveController.step does. ``status`` holds the last status code.
    """

    def __init__(self, setup, mode=None):
        self.problem = compile_setup(setup, mode)
        p = self.problem
        self._step = _entry("controller_step")
        self._P = p.vector
        self._scr = np.zeros(int(_entry("scratch_size")(p.n, p.m, p.d)))
        self._u = np.zeros(p.n)
        self.status = 0
        self.reset()

    def reset(self) -> None:
        self.state = L.initial_state(self.problem.vector)  # as the compiled loop starts a run

    def step(self, q, qd, f, t) -> np.ndarray:
        """Torque u (n,) for the measurement at time t; advances the estimates."""
        if type(q) is not np.ndarray:
            q = np.asarray(q, dtype=float)
        if type(qd) is not np.ndarray:
            qd = np.asarray(qd, dtype=float)
        status = self._step(self._P, self.state, self._scr, q, qd, float(f), float(t), self._u)
        if status < 0:
            raise SingularityError(singular_reason(t, q))
        self.status = status
        return self._u.copy()


WARM_UP_PARTS = (
    "run_one",
    "lanes",
    "lanes_pow",
    "lanes_full",
    "lanes_full_pow",
    "lanes_cart",
    "lanes_full_cart",
)


def warm_up(parts=WARM_UP_PARTS) -> None:
    """Load (or, the first time ever, compile) the compiled entry points: of the per-run loop
    and the controller step, which share their compiled closed loop (``run_one``), the
    vectorised loop for mu = 1 (``lanes``) and for mu != 1 (``lanes_pow``), the vectorised loop
    beyond the plain case for mu = 1 (``lanes_full``) and for mu != 1 (``lanes_full_pow``), the
    3-axis Cartesian robot's in the plain case (``lanes_cart``, both exponents) and beyond it
    (``lanes_full_cart``, one loop for every exponent); all of them by default.
    ``controller_step``, the step's own part before it shared the per-run loop's, is still
    taken, as ``run_one``."""
    parts = {"run_one" if p == "controller_step" else p for p in parts}
    unknown = set(parts) - set(WARM_UP_PARTS)
    if unknown:
        raise ValueError(f"unknown warm-up parts {sorted(unknown)}; known: {', '.join(WARM_UP_PARTS)}")
    from . import lanes

    if "run_one" in parts:
        _entry("run_one")
        _entry("controller_step")
        _entry("scratch_size")
    if "lanes" in parts or "lanes_pow" in parts:
        lanes.warm_up(plain="lanes" in parts, power="lanes_pow" in parts)
    if "lanes_full" in parts or "lanes_full_pow" in parts:
        from . import lanes_full

        lanes_full.warm_up(plain="lanes_full" in parts, power="lanes_full_pow" in parts)
    if "lanes_cart" in parts:
        from . import lanes_cart

        lanes_cart.warm_up(plain=True, power=True)
    if "lanes_full_cart" in parts:
        from . import lanes_full_cart

        lanes_full_cart.warm_up(plain=True, power=True)
