"""The Python side of the vectorised loops: which problems run in a block of which loop, and
how a block's arrays are filled.

:mod:`.lanes` (the plain case), :mod:`.lanes_cart` (its 3-D twin for the 3-axis Cartesian robot),
:mod:`.lanes_full` (sensors, the supervisor, contact events, jitter, every reference kind) and
:mod:`.lanes_full_cart` (the same for the Cartesian robot) are the compiled loops; this module
plans a batch into their
blocks (:func:`plan`), packs a block (:func:`block_arrays`) and runs it (:func:`run_lanes`).
It is kept apart from the compiled modules so that the numba cache of the loops, stamped with
their sources, survives an edit here.
"""

from __future__ import annotations

import functools
import math
import weakref

import numpy as np

from ..controller import law
from ..controller import safety as sf
from ..plants import sensors as sn
from ..robots.kernels import PLANAR2_NPARAMS
from . import lanes, lanes_cart, lanes_full, lanes_full_cart
from . import layout as L
from .lanes import (
    LANES,
    N_REF_TERMS,
    N_ROWS,
    P_ALPHA,
    P_D00,
    P_FBAND,
    P_G_0,
    P_L1,
    P_MU,
    P_MUC,
    P_N00,
    P_NS0,
    P_RADIUS,
    P_REF,
    P_TAU0,
    SINCOS_MAX_ARG,
    T_OFF,
    TERM_LEN,
    Z_ALIVE,
    Z_DF,
    Z_MET,
    Z_OUTCOME,
    Z_Q1,
    Z_QD2,
    Z_TH0,
    finish_block,
    settle_cosine,
)
from .lanes_full import (
    F_CFG,
    F_JIT,
    F_QDL2,
    F_ROT,
    F_SUP,
    F_SUPERVISED,
    F_T,
    INF,
    N_ROT,
    N_SHIFT,
    N_STIFF,
    ROT_LEN,
    S_BURSTS,
    S_JIT,
    S_JSEED,
    S_NB,
    S_SEED,
    S_SP,
    SHIFT_LEN,
    STIFF_LEN,
    side_len,
)


def lane_support(prob) -> str | None:
    """None when the problem (a :class:`~.problem.FastProblem`) runs in a block of one of the
    vectorised loops, else why not."""
    if plain_support(prob) is None:
        return None
    return full_support(prob)


def _section(P, slot: int, rows_slot: int, width: int) -> np.ndarray:
    """A counted section of the problem vector P, (rows, width), read off its header (what
    layout.unpack makes of it, without unpacking the rest)."""
    o, r = int(P[slot]), int(P[rows_slot])
    return P[o : o + r * width].reshape(r, width)


def _is_cart3(h):
    """Whether the plant and the controller's model are both the 3-axis Cartesian robot (h: one
    problem vector's header, or the headers of many as rows)."""
    return (
        (h[..., L.H_ROBOT] == L.ROBOT_CARTESIAN)
        & (h[..., L.H_CROBOT] == L.ROBOT_CARTESIAN)
        & (h[..., L.H_N] == 3)
    )


def _is_planar(H):
    """Whether the plant and the controller's model are both the planar arm (H: headers as rows)."""
    return (H[:, L.H_ROBOT] == L.ROBOT_PLANAR2) & (H[:, L.H_CROBOT] == L.ROBOT_PLANAR2)


def _law_mu(V) -> np.ndarray:
    """The law's force exponent mu of each problem (V: their vectors as rows)."""
    return V[np.arange(len(V)), V[:, L.H_GAINS].astype(np.int64) + law.MU]


def _first_failures(checks, n: int) -> list:
    """Per problem, the message of the first of ``checks`` ((passes, message) pairs, one bool
    per problem each) that it fails, None where it passes them all."""
    ok = np.array([c for c, _ in checks]).reshape(len(checks), n)
    failed = ~ok.all(axis=0)
    out: list = [None] * n
    for i, first in zip(
        np.flatnonzero(failed).tolist(), np.argmin(ok[:, failed], axis=0).tolist(), strict=True
    ):
        out[i] = checks[first][1]
    return out


def _references_of(v, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The force and position reference sections of one problem vector (m position coordinates)."""
    fref = _section(v, L.H_FREF, L.H_FREF_ROWS, L.term_len(1))
    return fref, _section(v, L.H_PREF, L.H_PREF_ROWS, L.term_len(m))


def _first_ones_references(V, fo: int, fr: int, po: int, pr: int, m: int):
    """The force and position reference sections of the problems V (rows) that hold them at the
    same places (offsets fo, po, rows fr, pr), and which of them hold the first one's, bit for
    bit."""
    fref, pref = V[:, fo : fo + fr * L.term_len(1)], V[:, po : po + pr * L.term_len(m)]
    bits = np.concatenate((fref, pref), axis=1).view(np.int64)
    return fref, pref, np.all(bits == bits[:1], axis=1)


def _stacked(problems) -> np.ndarray:
    """The problems' vectors as the rows of one array (zeros after a shorter one's end)."""
    vecs = [p.vector for p in problems]
    width = max((v.size for v in vecs), default=L.N_HEADER)
    if vecs and all(v.size == width for v in vecs):
        return np.concatenate(vecs).reshape(len(vecs), width)
    V = np.zeros((len(vecs), width))
    for b, v in enumerate(vecs):
        V[b, : v.size] = v
    return V


def plain_support(prob) -> str | None:
    """None when the problem runs in this module's loop (the plain case, on the planar arm or the
    3-axis Cartesian robot), else why not."""
    return _plain_reasons(_stacked([prob]))[0]


def _plain_reasons(V) -> list:
    """:func:`plain_support` of each problem (V: their vectors, :func:`_stacked`): the header
    checks on all of them at once, then the references of those that pass, once per distinct
    reference (a batch plans every run through here)."""
    H = V[:, : L.N_HEADER]
    checks = (
        (_is_planar(H) | _is_cart3(H), "a robot other than the planar arm and the 3-axis Cartesian robot"),
        (H[:, L.H_SAME_ROBOT] > 0.0, "a controller model that differs from the plant's robot"),
        (H[:, L.H_EVENTS_ROWS] == 0.0, "contact events"),
        (~(H[:, L.H_SUPERVISED] > 0.0), "the supervised controller"),
        (~(H[:, L.H_SENSED] > 0.0), "sensor models"),
        (H[:, L.H_JITTER] == 0.0, "timing jitter"),
    )
    checks = [(ok, f"the vectorised loop does not cover {what}") for ok, what in checks]
    out = _first_failures(checks, len(V))
    idx = np.array([i for i, why in enumerate(out) if why is None], dtype=np.int64)
    if idx.size == 0:
        return out
    where = H[idx][:, [L.H_FREF, L.H_FREF_ROWS, L.H_PREF, L.H_PREF_ROWS, L.H_M, L.H_DURATION]]
    places: dict[tuple, list[int]] = {}
    for i, place in zip(idx.tolist(), map(tuple, where.tolist()), strict=True):
        places.setdefault(place, []).append(i)
    for (fo, fr, po, pr, m, duration), members in places.items():
        m = int(m)
        fref, pref, same = _first_ones_references(V[members], int(fo), int(fr), int(po), int(pr), m)
        first = _references_reason(fref[0].tobytes(), pref[0].tobytes(), m, duration)
        for j, (i, shared) in enumerate(zip(members, same.tolist(), strict=True)):
            out[i] = (
                first if shared else _references_reason(fref[j].tobytes(), pref[j].tobytes(), m, duration)
            )
    return out


@functools.lru_cache(maxsize=256)
def _references_reason(fref: bytes, pref: bytes, m: int, duration: float) -> str | None:
    """Why the plain loop cannot evaluate these references (the force and position sections'
    bytes, m position coordinates) over a run of this duration, None when it can; a batch's runs
    mostly share theirs."""
    for name, raw, k in (("force", fref, 1), ("position", pref, m)):
        terms = np.frombuffer(raw).reshape(-1, L.term_len(k))
        if terms.shape[0] > N_REF_TERMS:
            return f"the vectorised loop takes {N_REF_TERMS} {name} reference terms at most"
        if any(row[L.R_KIND] not in (L.REF_CONSTANT, L.REF_SINUSOID) for row in terms):
            return f"the vectorised loop evaluates Constant and Sinusoid {name} references only"
        for row in terms:
            if row[L.R_KIND] == L.REF_SINUSOID:
                phase = np.abs(row[L.R_A + 2 * k : L.R_A + 3 * k]).max()
                if abs(row[L.R_OMEGA]) * duration + phase > SINCOS_MAX_ARG:
                    return (
                        f"the vectorised loop's sin/cos is exact to |x| <= {SINCOS_MAX_ARG:g} rad; the "
                        f"{name} reference's phase omega t + phi goes beyond it"
                    )
    return None


def block_key(prob) -> tuple:
    """Problems with equal keys can share a block (the period loop is the block's); the first
    entry names the loop ("plain": :mod:`.lanes`'s, "cart": :mod:`.lanes_cart`'s, "full":
    :mod:`.lanes_full`'s, "full_cart": :mod:`.lanes_full_cart`'s), the last whether the block
    needs pow (a force-law exponent mu != 1)."""
    key = _PLANNED.get(prob)
    if key is not None:
        return key
    if plain_support(prob) is not None:
        return full_key(prob)
    return _plain_keys(_stacked([prob]))[0]


# The block keys plan found, by the first problem of each block (a FastProblem does not change):
# a block is not keyed again when it is packed and run.
_PLANNED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _plain_keys(V) -> list:
    """The block keys of problems the plain loops run (V: their vectors), all at once."""
    H = V[:, : L.N_HEADER]
    power = (H[:, L.H_MU_C] != 1.0) | (_law_mu(V) != 1.0)
    loop = np.where(_is_cart3(H), "cart", "plain").tolist()
    return [(a, *clock, p) for a, clock, p in zip(loop, _clocks(H), power.tolist(), strict=True)]


def _clocks(H) -> list:
    """What every block key holds of each problem's header (H: headers as rows): (dt, duration,
    substeps, window, force_window)."""
    return list(
        zip(
            *(H[:, c].tolist() for c in (L.H_DT, L.H_DURATION)),
            *(H[:, c].astype(np.int64).tolist() for c in (L.H_SUBSTEPS, L.H_WINDOW)),
            H[:, L.H_FORCE_WINDOW].tolist(),
            strict=True,
        )
    )


def _covered_keys(problems) -> list:
    """The block key of each problem a vectorised loop runs, else None (each check made once)."""
    V = _stacked(problems)
    reasons = _plain_reasons(V)
    plain = [i for i, why in enumerate(reasons) if why is None]
    out: list = [None] * len(problems)
    for i, key in zip(plain, _plain_keys(V[plain]), strict=True):
        out[i] = key
    rest = [i for i, why in enumerate(reasons) if why is not None]
    if rest:
        full = [i for i, why in zip(rest, _full_reasons(V[rest]), strict=True) if why is None]
        for i, key in zip(full, _full_keys(V[full]), strict=True):
            out[i] = key
    return out


def _ref_rows(terms, k):
    """Per channel of a reference (k components), N_REF_TERMS rows of TERM_LEN values."""
    out = np.zeros((k, N_REF_TERMS, TERM_LEN))
    for j, row in enumerate(terms):
        for i in range(k):
            off = row[L.R_A + i]
            if row[L.R_KIND] == L.REF_CONSTANT:
                out[i, j, T_OFF] = off
                continue
            a, ph, w = row[L.R_A + k + i], row[L.R_A + 2 * k + i], row[L.R_OMEGA]
            # a == 0: offset + 0 sin(...) is the offset exactly (loop.reference_at skips it too)
            out[i, j] = (float(a != 0.0), off, a, a * w, -a * w**2.0, w, ph)
    return out


# The parameter rows P_L1 ... P_MUC and the state rows Z_Q1 ... Z_DF, each a run of consecutive
# rows: a lane's column is one concatenation (see _plain_column).
assert (P_L1, P_NS0, P_RADIUS, P_ALPHA, P_D00, P_G_0, P_N00, P_TAU0, P_FBAND, P_MU, P_MUC) == (
    0,
    11,
    15,
    19,
    25,
    29,
    33,
    35,
    37,
    41,
    42,
)
assert (Z_QD2 - Z_Q1, Z_DF - Z_Q1, Z_OUTCOME - Z_ALIVE) == (3, 8, 1) and Z_TH0 == Z_QD2 + 1
_GAINS = [law.ALPHA, law.BETA, law.GAMMA, law.K_F, law.EPSILON, law.RADIUS]


def _gather_plan(*runs) -> tuple[np.ndarray, ...]:
    """Where each row of a block comes from in its lanes' problem vectors: runs are (first row,
    parts), the rows from the first on filled by parts in order, each (header slot, entries) for
    a section (entries indexing into it) or (header slot, None) for a header scalar. Returns
    (row, slot, entry, is_section) per row."""
    row, slot, entry, is_sec = [], [], [], []
    for first, parts in runs:
        cells = [
            (s, e, entries is not None) for s, entries in parts for e in ([0] if entries is None else entries)
        ]
        for k, (s, e, sec) in enumerate(cells):
            row.append(first + k)
            slot.append(s)
            entry.append(e)
            is_sec.append(sec)
    return np.array(row), np.array(slot), np.array(entry), np.array(is_sec)


# Rows P_L1 ... P_MUC of a lane, the values the plain loop reads in row order; P_THETA0 and the
# row after it (contact.theta and n_s . p_s) are computed, their slots here are placeholders.
_R2, _NP = range(2), range(PLANAR2_NPARAMS)
_PLAIN_ROWS = (
    0,
    (
        (L.H_ROBOT_P, _NP),
        (L.H_NORMAL0, _R2),
        (L.H_POINT0, _R2),
        (L.H_RADIUS, None),
        (L.H_K0, None),
        (L.H_K0, None),  # contact.theta (computed)
        (L.H_K0, None),  # n_s . p_s (computed)
        (L.H_GAINS, _GAINS),
        (L.H_DAMPING, range(4)),
        (L.H_GAMMA, _R2),
        (L.H_GAMMA_N, _R2),
        (L.H_N0, _R2),
        (L.H_TAU_ACT, _R2),
        (L.H_FORCE_BAND, None),
        (L.H_TANGENTIAL_BAND, None),
        (L.H_DIVERGENCE_SPEED, None),
        (L.H_WRAPPED, None),
        (L.H_GAINS, [law.MU]),
        (L.H_MU_C, None),
    ),
)
# Rows Z_Q1 ... Z_DF of a lane: the initial joint state and estimates.
_STATE_ROWS = (Z_Q1, ((L.H_Q0, _R2), (L.H_QD0, _R2), (L.H_THETA0, _R2), (L.H_NHAT0, _R2), (L.H_DF0, None)))
_PLAIN_GATHER = _gather_plan(_PLAIN_ROWS, _STATE_ROWS)


def _gather_into(P: np.ndarray, V: np.ndarray, plan) -> None:
    """The rows of plan (see :func:`_gather_plan`) of every lane's problem vector (the rows of
    V) into the block's rows P, (rows, lanes): one gather for the block."""
    P[plan[0]] = _gathered(V, plan)


def _gathered(V: np.ndarray, plan) -> np.ndarray:
    """The values of plan's rows in every lane's problem vector, (rows, lanes)."""
    _, slot, entry, is_sec = plan
    offsets = V[:, slot[is_sec]]
    if np.all(offsets == offsets[0]):  # the sections at the same places in every lane
        at = slot.copy()
        at[is_sec] = offsets[0].astype(np.int64) + entry[is_sec]
        return V[:, at].T
    at = np.broadcast_to(slot, (V.shape[0], slot.size)).copy()
    at[:, is_sec] = offsets.astype(np.int64) + entry[is_sec]  # offsets: exact integers
    return np.take_along_axis(V, at, axis=1).T


def _lane_vectors(problems) -> np.ndarray:
    """The block's problem vectors as the rows of one array (LANES, longest), a short block
    padded with copies of its last problem."""
    return _stacked([problems[min(b, len(problems) - 1)] for b in range(LANES)])


def _fill_plain(V, Z, rows: int, refs: bool) -> None:
    """The rows every loop reads, for all LANES lanes at once (V: the block's problem vectors,
    :func:`_lane_vectors`): parameters, initial state, metrics; with ``refs`` the plain loop's
    reference rows."""
    P = Z[: rows * LANES].reshape(rows, LANES)
    _gather_into(P, V, _PLAIN_GATHER)
    _contact_theta(P, P_RADIUS + 1, P_MUC, P_RADIUS + 2, P_NS0, P_NS0 + 2, 2)
    _start(P)
    if refs:
        _fill_references(P, V, P_REF, 2)


def _contact_theta(P, k_row: int, mu_row: int, theta_row: int, ns_row: int, ps_row: int, d: int) -> None:
    """The rows theta_row and theta_row + 1 of every lane: contact.theta, k_s^(-1/mu), as
    loop.fill_row computes it (one numpy scalar power per lane), and n_s . p_s in the per-run
    loop's order of operations (the d entries of n_s and p_s from ns_row and ps_row on)."""
    ks, mus = P[k_row].tolist(), P[mu_row].tolist()
    theta = None
    if all(0.0 < k < math.inf for k in ks):  # Python's float power is the C library's pow here,
        try:  # where it raises nothing
            theta = [k ** (-1.0 / mu) for k, mu in zip(ks, mus, strict=True)]
        except (ZeroDivisionError, OverflowError):
            pass
    if theta is None:  # numpy's scalar power gives inf or 0 where Python's raises, as the loops
        with np.errstate(divide="ignore", over="ignore"):
            theta = [k ** (-1.0 / mu) for k, mu in zip(P[k_row], P[mu_row], strict=True)]
    P[theta_row] = theta
    acc = 0.0
    for i in range(d):
        acc = acc + P[ns_row + i] * P[ps_row + i]
    P[theta_row + 1] = acc


def _block_array(rows: int, window: int, tail: int = 0) -> np.ndarray:
    """A block's Z: ``rows`` rows of zeros, the metrics ring (``window`` * RING_COLS rows, not
    set: a lane's ring row is written before the metrics read it, and the metrics read only the
    rows written, as the per-run loop's ring), then ``tail`` rows of zeros."""
    Z = np.empty((rows + window * L.RING_COLS + tail) * LANES)
    Z[: rows * LANES] = 0.0
    Z[(rows + window * L.RING_COLS) * LANES :] = 0.0
    return Z


def _start(P) -> None:
    """Every lane alive, its outcome ok, its metrics as loop.metrics_init starts them (P: the
    block's rows, (rows, LANES), zeros)."""
    P[Z_ALIVE] = 1.0
    P[Z_OUTCOME] = float(L.OUT_OK)
    met = P[Z_MET : Z_MET + L.N_METRICS]
    met[L.MT_MAX_DF] = met[L.MT_MAX_DV] = met[L.MT_MAX_KHAT] = -np.inf
    met[L.MT_MIN_F] = np.inf
    met[L.MT_FIRST_LOST_T] = np.nan


def _fill_references(P, V, row: int, m: int) -> None:
    """Each lane's reference rows of the plain loops from row ``row`` on: f_d's channel, then
    the m channels of p_d, N_REF_TERMS terms each (one conversion per distinct reference)."""
    end = row + (1 + m) * N_REF_TERMS * TERM_LEN
    slots = [L.H_FREF, L.H_FREF_ROWS, L.H_PREF, L.H_PREF_ROWS]
    if np.all(V[:, slots] == V[0, slots]):  # the sections at the same places: compare their bits
        fref, pref, same = _first_ones_references(V, *V[0, slots].astype(np.int64).tolist(), m)
        if same.all():  # the block's lanes share them: one conversion
            P[row:end] = _lane_references(fref[0].tobytes(), pref[0].tobytes(), m)[:, None]
            return
    for b, v in enumerate(V):
        fref, pref = _references_of(v, m)
        P[row:end, b] = _lane_references(fref.tobytes(), pref.tobytes(), m)


@functools.lru_cache(maxsize=256)
def _lane_references(fref: bytes, pref: bytes, m: int) -> np.ndarray:
    """The plain loops' reference rows of these reference sections (their bytes; one conversion
    per distinct reference), read-only."""
    f = np.frombuffer(fref).reshape(-1, L.term_len(1))
    p = np.frombuffer(pref).reshape(-1, L.term_len(m))
    out = np.concatenate([_ref_rows(f, 1), _ref_rows(p, m)]).ravel()
    out.flags.writeable = False
    return out


# The rows of lanes_cart: its parameters C_M1 ... C_MUC (C_G3, C_THT0 and C_THT1 computed, their
# slots here placeholders) and its state C_Q1 ... C_DF; the rows fold reads (the settling bands,
# whether the run has wrappers) are lanes'.
_R3 = range(3)
assert lanes_cart.C_MUC - lanes_cart.C_M1 == 45 and lanes_cart.C_DF - lanes_cart.C_Q1 == 11
_CART_ROWS = (
    lanes_cart.C_M1,
    (
        (L.H_ROBOT_P, _R3),  # the masses
        (L.H_ROBOT_P, [3]),  # m3 g0 (computed)
        (L.H_ROBOT_P, [4, 5, 6]),  # the offset
        (L.H_NORMAL0, _R3),
        (L.H_POINT0, _R3),
        (L.H_RADIUS, None),
        (L.H_K0, None),
        (L.H_K0, None),  # contact.theta (computed)
        (L.H_K0, None),  # n_s . p_s (computed)
        (L.H_GAINS, _GAINS),
        (L.H_DAMPING, range(9)),
        (L.H_GAMMA, _R2),
        (L.H_GAMMA_N, _R3),
        (L.H_N0, _R3),
        (L.H_TAU_ACT, _R3),
        (L.H_DIVERGENCE_SPEED, None),
        (L.H_GAINS, [law.MU]),
        (L.H_MU_C, None),
    ),
)
_CART_STATE = (
    lanes_cart.C_Q1,
    ((L.H_Q0, _R3), (L.H_QD0, _R3), (L.H_THETA0, _R2), (L.H_NHAT0, _R3), (L.H_DF0, None)),
)
_SHARED_ROWS = (
    lanes.P_FBAND,
    ((L.H_FORCE_BAND, None), (L.H_TANGENTIAL_BAND, None), (L.H_DIVERGENCE_SPEED, None), (L.H_WRAPPED, None)),
)
_CART_GATHER = _gather_plan(_SHARED_ROWS, _CART_ROWS, _CART_STATE)


def cart_arrays(problems, window: int) -> np.ndarray:
    """Z of a :mod:`.lanes_cart` block of these problems (one block key; a short block padded with
    copies of its last problem)."""
    C = lanes_cart
    Z = _block_array(C.N_ROWS, window)
    V = _lane_vectors(problems)
    P = Z[: C.N_ROWS * LANES].reshape(C.N_ROWS, LANES)
    _fill_cart(P, V)
    _fill_references(P, V, C.C_REF, C.N_CHANNELS - 1)
    return Z


def _fill_cart(P, V) -> None:
    """The rows of :mod:`.lanes_cart` but its references, for all LANES lanes at once (P: the
    block's rows, (rows, LANES), zeros; V: the block's problem vectors)."""
    C = lanes_cart
    _gather_into(P, V, _CART_GATHER)
    P[C.C_G3] = P[C.C_M3] * P[C.C_G3]  # robots.kernels.cartesian_terms_into's g[2] = m3 g0
    _contact_theta(P, C.C_K, C.C_MUC, C.C_THT0, C.C_NS0, C.C_PS0, 3)
    _start(P)


def plan(problems) -> tuple[list[list[int]], list[int]]:
    """Split problems into blocks (lists of indices, at most LANES each, of one block_key, every
    problem covered by lane_support) and the rest (indices) for the per-run loop.

    Every covered problem goes into a block, a short last block padded with copies: the lanes
    never mix, so a run's result is the same bit for bit whatever runs share its block, and a
    campaign's table does not depend on how its runs were batched (or resumed: the process that
    compiles a loop runs the machine code the cache holds, see :func:`.lanes.compile_loop`)."""
    planner = Planner()
    blocks, rest = planner.add(list(enumerate(problems)))
    return blocks + planner.close(), rest


class Planner:
    """:func:`plan` for problems that come in parts: :meth:`add` returns the blocks that are
    full (LANES problems of one key) as soon as they are, :meth:`close` the short ones left, so
    that a batch's first blocks can run while the rest of it is still being compiled. Each
    problem comes with the caller's index, which the blocks hold."""

    def __init__(self) -> None:
        self._open: dict[tuple, list] = {}

    def add(self, items) -> tuple[list[list], list]:
        """Take (index, problem) pairs: the blocks now full, and the indices of the problems no
        vectorised loop runs."""
        items = list(items)
        if not items:
            return [], []
        blocks, rest = [], []
        for (i, prob), key in zip(items, _covered_keys([p for _, p in items]), strict=True):
            if key is None:
                rest.append(i)
                continue
            group = self._open.setdefault(key, [])
            group.append((i, prob))
            if len(group) == LANES:
                blocks.append(self._block(key, group))
                del self._open[key]
        return blocks, rest

    def close(self) -> list[list]:
        """The short blocks left, one per key (every problem added is then in a block)."""
        blocks = [self._block(key, group) for key, group in self._open.items()]
        self._open.clear()
        return blocks

    @staticmethod
    def _block(key: tuple, group: list) -> list:
        _PLANNED[group[0][1]] = key  # a block is keyed by its first problem
        return [i for i, _ in group]


def run_lanes(problems, arrays=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """One block: up to LANES problems of one :func:`block_key`, each passing
    :func:`lane_support`, padded to LANES with copies of the last, run on ``arrays`` (default:
    :func:`block_arrays` of the problems). Returns (metrics vector, info vector) per problem, as
    loop.run_one fills them with stride 0 (releases the GIL)."""
    if not 1 <= len(problems) <= LANES:
        raise ValueError(f"a block takes 1 to {LANES} problems, got {len(problems)}")
    key = block_key(problems[0])
    if key[0] in _FULL_LOOPS:
        return run_full(problems, arrays)
    loop, dt, duration, substeps, window, force_window, power = key
    module = lanes_cart if loop == "cart" else lanes
    Z = block_arrays(problems) if arrays is None else arrays
    (module.run_block_pow if power else module.run_block)(
        Z, dt, duration, substeps, window, settle_cosine(), reference_terms(problems)
    )
    n = 3 if loop == "cart" else 2
    met, info = np.empty((L.N_METRICS, LANES)), np.zeros((L.info_len(n), LANES))
    finish_block(Z, module.N_ROWS, window, force_window, met, info)
    return [(met[:, b].copy(), info[:, b].copy()) for b in range(len(problems))]


def reference_terms(problems) -> int:
    """The most reference terms any channel of these problems has (the plain loops evaluate as
    many per channel; at least 1, at most N_REF_TERMS)."""
    h = [p.vector for p in problems]
    return max(1, max(max(int(v[L.H_FREF_ROWS]), int(v[L.H_PREF_ROWS])) for v in h))


def block_arrays(problems):
    """The arrays a block of these problems (one :func:`block_key`) runs on, packed: Z for a
    plain block, (Z, S, FR, PR, scr) for a full one."""
    key = block_key(problems[0])
    if key[0] in _FULL_LOOPS:
        return full_arrays(problems)
    if key[0] == "cart":
        return cart_arrays(problems, key[4])
    Z = _block_array(N_ROWS, key[4])
    _fill_plain(_lane_vectors(problems), Z, N_ROWS, refs=True)
    return Z


def warm_up_keys(keys) -> None:
    """Load (or compile) the loops that blocks of these :func:`block_key` keys run."""
    plain = {k[-1] for k in keys if k[0] == "plain"}
    lanes.warm_up(plain=False in plain, power=True in plain)
    cart = {k[-1] for k in keys if k[0] == "cart"}
    if cart:
        lanes_cart.warm_up(plain=False in cart, power=True in cart)
    for name, module in _FULL_LOOPS.items():
        full = {k[-1] for k in keys if k[0] == name}
        if full:
            module.warm_up(plain=False in full, power=True in full)


def _events_by_kind(events):
    """A problem's event rows (E_* columns) split into its rotations, shifts and stiffness
    changes."""
    return tuple(events[events[:, L.E_KIND] == kind] for kind in (L.EV_ROTATION, L.EV_SHIFT, L.EV_STIFFNESS))


def full_support(prob) -> str | None:
    """None when the loop of :mod:`.lanes_full` (or, for the 3-axis Cartesian robot,
    :mod:`.lanes_full_cart`) runs the problem, else why not."""
    return _full_reasons(_stacked([prob]))[0]


def _full_reasons(V) -> list:
    """:func:`full_support` of each problem (V: their vectors, :func:`_stacked`): the header
    checks on all at once, then the events of those that have some."""
    H = V[:, : L.N_HEADER]
    checks = (
        (
            _is_planar(H) | _is_cart3(H),
            "the vectorised loop covers the planar arm and the 3-axis Cartesian robot only",
        ),
        (
            H[:, L.H_SAME_ROBOT] > 0.0,
            "the vectorised loop needs the controller's model to be the plant's arm",
        ),
    )
    out = _first_failures(checks, len(V))
    for i in np.flatnonzero(H[:, L.H_EVENTS_ROWS] > 0).tolist():
        if out[i] is None:
            out[i] = _events_reason(_section(V[i], L.H_EVENTS, L.H_EVENTS_ROWS, L.EV_LEN))
    return out


def _events_reason(events) -> str | None:
    """Why lanes_full's event slots cannot hold these events (E_* rows), None when they can."""
    rot, shift, stiff = _events_by_kind(events)
    for rows, cap, what in (
        (rot, N_ROT, "rotation"),
        (shift, N_SHIFT, "shift"),
        (stiff, N_STIFF, "stiffness"),
    ):
        if rows.shape[0] > cap:
            return f"the vectorised loop takes {cap} {what} events at most, got {rows.shape[0]}"
    for row in rot:
        if abs(row[L.E_VALUE] * row[L.E_DURATION]) > SINCOS_MAX_ARG:
            return (
                f"the vectorised loop's sin/cos is exact to |x| <= {SINCOS_MAX_ARG:g} rad; a "
                "surface rotation's angle goes beyond it"
            )
    return None


def full_key(prob) -> tuple:
    """The block key of a problem for :mod:`.lanes_full`: problems with equal keys share a block
    (the period loop, the delay line's length, without jitter the references, which the loop
    evaluates once for the block, and whether it needs pow)."""
    return _full_keys(_stacked([prob]))[0]


def _full_keys(V) -> list:
    """:func:`full_key` of each problem (V: their vectors), the header read all at once."""
    H = V[:, : L.N_HEADER]
    jitter = (H[:, L.H_JITTER] != 0.0).tolist()
    delay = H[:, L.H_DELAY].astype(np.int64).tolist()
    cart = _is_cart3(H)
    # (lanes_full_cart has one loop, with pow, for every exponent)
    power = (cart | (H[:, L.H_MU_C] != 1.0) | (_law_mu(V) != 1.0)).tolist()
    loop = np.where(cart, "full_cart", "full").tolist()
    out = []
    for v, name, clock, dl, jit, p in zip(V, loop, _clocks(H), delay, jitter, power, strict=True):
        refs = None
        if not jit:
            fref, pref = _references_of(v, int(v[L.H_M]))
            refs = (fref.shape, fref.tobytes(), pref.shape, pref.tobytes())
        out.append((name, *clock, dl, jit, refs, p))
    return out


def full_arrays(problems):
    """The block's arrays for up to LANES problems of one :func:`full_key`: Z, S, FR, PR, scr
    (see :func:`.lanes_full.run_block`), filled from the stacked problem vectors."""
    V = _lane_vectors(problems)
    H = V[:, : L.N_HEADER]
    window, delay = int(H[0, L.H_WINDOW]), int(H[0, L.H_DELAY])
    cart = bool(_is_cart3(H[0]))
    module = lanes_full_cart if cart else lanes_full
    rows, m = module.N_ROWS, 3 if cart else 2
    Z = _block_array(rows, window, delay + 1)
    P = Z[: rows * LANES].reshape(rows, LANES)
    if cart:
        _fill_cart(P, V)
    else:
        _fill_plain(V, Z, rows, refs=False)
    gather, coef, ev_rows = _FULL_CART_PLAN if cart else _FULL_PLAN
    _gather_into(P, V, gather)
    # safety.screen_into's filter coefficient, the same operations (math.exp is the C library's)
    P[coef] = [
        1.0 - math.exp(-2.0 * np.pi * f * dt)
        for f, dt in zip(P[coef].tolist(), H[:, L.H_DT].tolist(), strict=True)
    ]
    P[ev_rows] = _events_column(np.zeros((0, L.EV_LEN)), 1.0, m)[:, None]
    for b in np.flatnonzero(H[:, L.H_EVENTS_ROWS] > 0).tolist():
        P[ev_rows, b] = _events_column(
            _section(V[b], L.H_EVENTS, L.H_EVENTS_ROWS, L.EV_LEN), V[b, L.H_MU_C], m
        )
    nb = H[:, L.H_BURSTS_ROWS].astype(np.int64)
    S = np.zeros((LANES, side_len(int(nb.max()))))
    S[:, [S_SEED, S_JIT, S_JSEED, S_NB]] = H[
        :, [L.H_SENSOR_SEED, L.H_JITTER, L.H_JITTER_SEED, L.H_BURSTS_ROWS]
    ]
    S[:, S_SP : S_SP + sn.N_SP] = _gathered(V, _SP_GATHER).T
    for b in np.flatnonzero(nb).tolist():
        S[b, S_BURSTS : S_BURSTS + 2 * nb[b]] = _section(V[b], L.H_BURSTS, L.H_BURSTS_ROWS, 2).ravel()
    # the references, zero rows past a lane's own (Constant 0 terms, which add 0.0)
    FR = _terms_array(V, L.H_FREF, L.H_FREF_ROWS, L.term_len(1))
    PR = _terms_array(V, L.H_PREF, L.H_PREF_ROWS, L.term_len(m))
    return Z, S, FR, PR, np.zeros(lanes_full.scratch_len(m))


def _terms_array(V, slot: int, rows_slot: int, width: int) -> np.ndarray:
    """(LANES, most rows, width): each lane's counted section of reference terms, zero rows after
    its own."""
    rows = V[:, rows_slot].astype(np.int64)
    out = np.zeros((LANES, max(int(rows.max()), 1), width))
    offsets = V[:, slot].astype(np.int64)
    if np.all(offsets == offsets[0]) and np.all(rows == rows[0]):  # one slice for all lanes
        r, o = int(rows[0]), int(offsets[0])
        out[:, :r] = V[:, o : o + r * width].reshape(LANES, r, width)
        return out
    for b in range(LANES):
        out[b, : rows[b]] = _section(V[b], slot, rows_slot, width)
    return out


# Rows F_CFG ... F_QDL2 of a lane (lanes_full's rows in order: the supervisor's configuration, the
# sensors, the events, the clock and the supervisor's initial memory); the filter coefficient's
# row (_F_COEF) holds the filter frequency until it is computed, the event and clock rows are
# filled apart.
_F_COEF = F_CFG + sf.N_CFG + 5
_FULL_GATHER = _gather_plan(
    (
        F_CFG,
        (
            (L.H_CFG, range(sf.N_CFG)),
            (L.H_SUPERVISED, None),
            (L.H_TAU_CTRL, _R2),
            (L.H_THETA_REF, _R2),
            (L.H_CFG, [sf.C_FILTER_HZ]),  # the filter coefficient (computed)
            (L.H_SENSED, None),
            (L.H_SP, [sn.SP_BIAS, sn.SP_RESOLUTION, sn.SP_ENC_RES]),
            (L.H_JITTER, None),
        ),
    ),
    (F_SUP, ((L.H_SUP0, range(sf.SUP_HEAD + 4)),)),
)
_FULL_PLAN = (_FULL_GATHER, _F_COEF, slice(F_ROT, F_T))
_FC = lanes_full_cart
_FULL_CART_PLAN = (
    _gather_plan(
        (
            _FC.F_CFG,
            (
                (L.H_CFG, range(sf.N_CFG)),
                (L.H_SUPERVISED, None),
                (L.H_TAU_CTRL, _R3),
                (L.H_THETA_REF, _R2),
                (L.H_CFG, [sf.C_FILTER_HZ]),  # the filter coefficient (computed)
                (L.H_SENSED, None),
                (L.H_SP, [sn.SP_BIAS, sn.SP_RESOLUTION, sn.SP_ENC_RES]),
                (L.H_JITTER, None),
            ),
        ),
        (_FC.F_SUP, ((L.H_SUP0, range(sf.SUP_HEAD + 6)),)),
    ),
    _FC.F_FILTER_A,
    slice(_FC.F_ROT, _FC.F_T),
)
assert (_FC.F_JIT, _FC.F_T) == (
    _FC.F_CFG + sf.N_CFG + 11,
    _FC.F_ROT + N_ROT * _FC.ROT_LEN + N_SHIFT * SHIFT_LEN + N_STIFF * STIFF_LEN,
)
_FULL_LOOPS = {"full": lanes_full, "full_cart": lanes_full_cart}
_SP_GATHER = _gather_plan((0, ((L.H_SP, range(sn.N_SP)),)))


def _events_column(events, mu_c, d: int) -> np.ndarray:
    """The event slots of one lane (d = 2: lanes_full's, d = 3: lanes_full_cart's), from its
    event rows (E_* columns) and force-law exponent (unused slots start at +inf, so they never
    apply). A 3-D rotation's slots hold its unit axis, as loop.rotation_into normalises it."""
    rot_len = ROT_LEN if d == 2 else lanes_full_cart.ROT_LEN
    out = np.zeros(N_ROT * rot_len + N_SHIFT * SHIFT_LEN + N_STIFF * STIFF_LEN)
    out[0 : N_ROT * rot_len : rot_len] = INF
    out[N_ROT * rot_len :: SHIFT_LEN][: N_SHIFT + N_STIFF] = INF
    rot, shift, stiff = _events_by_kind(events)
    for e, ev in enumerate(rot):
        slot = [
            ev[L.E_START],
            ev[L.E_DURATION],
            ev[L.E_VALUE],
            ev[L.E_HAS_PIVOT],
            *ev[L.E_PIVOT : L.E_PIVOT + d],
        ]
        if d == 3:
            ax, ay, az = ev[L.E_AXIS : L.E_AXIS + 3].tolist()
            norm = math.sqrt(ax * ax + ay * ay + az * az)
            slot += [ax / norm, ay / norm, az / norm]
        out[e * rot_len : (e + 1) * rot_len] = slot
    o = N_ROT * rot_len
    for e, ev in enumerate(shift):
        out[o + e * SHIFT_LEN : o + (e + 1) * SHIFT_LEN] = (ev[L.E_START], ev[L.E_DURATION], ev[L.E_VALUE])
    o += N_SHIFT * SHIFT_LEN
    for e, ev in enumerate(stiff):
        k = ev[L.E_VALUE]
        out[o + e * STIFF_LEN : o + (e + 1) * STIFF_LEN] = (ev[L.E_START], k, k ** (-1.0 / mu_c))
    return out


assert (F_SUPERVISED, F_JIT, F_ROT, F_T, F_SUP, F_QDL2) == (
    F_CFG + sf.N_CFG,
    F_CFG + sf.N_CFG + 10,
    F_CFG + sf.N_CFG + 11,
    F_ROT + N_ROT * ROT_LEN + N_SHIFT * SHIFT_LEN + N_STIFF * STIFF_LEN,
    F_T + 2,
    F_SUP + sf.SUP_HEAD + 3,
)


def run_full(problems, arrays=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """One block of :mod:`.lanes_full` (see :func:`run_lanes`)."""
    if not 1 <= len(problems) <= LANES:
        raise ValueError(f"a block takes 1 to {LANES} problems, got {len(problems)}")
    key = block_key(problems[0])  # the key plan found, else the problem's full key
    if key[0] not in _FULL_LOOPS:
        key = full_key(problems[0])
    loop, dt, duration, substeps, window, force_window, delay, jitter, _, power = key
    module = _FULL_LOOPS[loop]
    Z, S, FR, PR, scr = full_arrays(problems) if arrays is None else arrays
    events = any(p.vector[L.H_EVENTS_ROWS] > 0.0 for p in problems)
    (module.run_block_pow if power else module.run_block)(
        Z, S, FR, PR, scr, dt, duration, substeps, window, settle_cosine(), delay, not jitter, events
    )
    n = 3 if loop == "full_cart" else 2
    met, info = np.empty((L.N_METRICS, LANES)), np.zeros((L.info_len(n), LANES))
    lanes.finish_block(Z, module.N_ROWS, window, force_window, met, info)
    return [(met[:, b].copy(), info[:, b].copy()) for b in range(len(problems))]
