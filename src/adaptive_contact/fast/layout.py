"""Layouts of the flat arrays the compiled loop reads and writes.

A run is one float64 *problem vector*: a header (scalars, and the offsets of the sections that
follow it). The loop keeps the controller estimates in a *state vector*, records one *row* per
recorded sample, accumulates the *metrics vector* of :func:`adaptive_contact.compute_metrics`
on the fly, and reports how the run ended in an *info vector*. Integers (counts, kinds, seeds)
are stored as exact floats.

The problem vector, the state vector and the record row are each declared once, as a table of
(name, shape) below; everything else about them is generated from the table when this module
is imported: the header slots ``H_<NAME>``, the unpacker
:func:`unpack` (the named views the loop reads, as a :data:`Problem` namedtuple), the state's
offsets :func:`state_layout` and initial value :func:`initial_state_into`, and the record's
:func:`columns`. :func:`generated_source` shows the generated functions. The packer, which
fills a problem vector from its fields, is :mod:`.packing`'s (outside the compiled loops' cache
stamp: packing is Python only).
"""

from __future__ import annotations

import linecache
from collections import namedtuple

import numpy as np
from numba.extending import register_jitable

# (the constants the tables' shapes name)
from ..controller.law import N_GAINS  # noqa: F401
from ..controller.safety import N_CFG, SUP_HEAD  # noqa: F401
from ..plants.sensors import N_SP  # noqa: F401

# Robot kinds (the kernels of robots/kernels.py).
ROBOT_PLANAR2, ROBOT_CARTESIAN = 0, 1

# Contact events: one row of EV_LEN entries each.
EV_SHIFT, EV_ROTATION, EV_STIFFNESS = 0, 1, 2
(E_KIND, E_START, E_DURATION, E_VALUE, E_HAS_PIVOT) = range(5)
E_PIVOT = 5  # 3 entries (d used)
E_AXIS = 8  # 3 entries (3-D rotations)
EV_LEN = 11

# Reference terms (a trajectory is the sum of its terms): kind, omega, duration, t0, then
# three k-vectors A, B, C (constant: A = value; sinusoid: A = offset, B = amplitude, C = phase;
# minimum jerk: A = start, B = end). A piecewise-linear trajectory is one segment term per pair
# of knots (t0, T: the knots, omega 1 for the first segment, whose left knot is held instead;
# A = the value at t0, B = the slope) and one hold term (t0, T: the first and last knots; A, B:
# the values held before and after them).
REF_CONSTANT, REF_SINUSOID, REF_MINJERK, REF_SEGMENT, REF_HOLD = 0, 1, 2, 3, 4
R_KIND, R_OMEGA, R_T, R_T0, R_A = 0, 1, 2, 3, 4


@register_jitable
def term_len(k):
    """Length of one reference term of dimension k."""
    return R_A + 3 * k


# --- Metrics vector (see adaptive_contact.metrics.compute_metrics) ---------------------------
(
    MT_SAMPLES,
    MT_T_FIRST,
    MT_T_LAST,
    MT_FORCE_SETTLE,
    MT_TAN_SETTLE,
    MT_NORMAL_SETTLE,
    MT_ANG_FIRST,
    MT_ANG_LAST,
    MT_MAX_DF,
    MT_MAX_ABS_DF_05,
    MT_ETAN_LAST,
    MT_CONTACT_LOST,
    MT_MIN_F,
    MT_FIRST_LOST_T,
    MT_V_FIRST,
    MT_V_LAST,
    MT_MAX_DV,
    MT_DV_NAN,
    MT_MAX_ABS_V,
    MT_V_NAN,
    MT_MAX_ABS_U,
    MT_NONFINITE_U,
    MT_TH0_LAST,
    MT_TH1_LAST,
    MT_MAX_KHAT,
    MT_NONFINITE_FMEAS,
    MT_NONFINITE_SERIES,
    MT_RMS_LAST2,
    MT_MAX_REL_WINDOW,
    MT_RING_ROWS,
    MT_ANG_WIN_MAX,
    MT_ANG_WIN_RMS,
    MT_ETAN_WIN_MAX,
    MT_ETAN_WIN_RMS,
    MT_STATUS,
) = range(35)
N_STATUS = 6  # status codes 0..5 of controller.safety; MT_STATUS + 6 counts any other code
N_METRICS = MT_STATUS + N_STATUS + 1
# The ring buffer keeps (t, f - f_d, f_d, normal-angle error, e_tan) of the last samples for the
# windowed metrics (the vectorised loop holds the angle as its cosine until the end).
RING_COLS = 5
RMS_WINDOW_S = 2.0  # compute_metrics' rms_force_error_last_2s_N

# --- Info vector: how the run ended ----------------------------------------------------------
OUT_OK, OUT_SINGULAR, OUT_DIVERGED = 0, 1, 2
I_OUTCOME, I_ROWS, I_SAMPLES, I_T_STOP, I_JM = range(5)
I_Q = 5  # the measured q at a singular stop (n entries)


@register_jitable
def info_len(n):
    return I_Q + n


# --- The tables ------------------------------------------------------------------------------
# A shape is a tuple of dimensions, each an int or an expression in n, m, d and this module's
# constants; "*" (first dimension only) is a row count the problem vector's header records. In
# the problem vector a scalar is one of "int", "bool", "float" (how the loop reads it, all
# stored as floats) and lives in the header; a section follows the header, its offset (and row
# count) in the header.

# The problem vector: one run, as the loop reads it (``unpack(P).<name>``).
PROBLEM = (
    ("n", "int"),  # joints
    ("m", "int"),  # task coordinates
    ("d", "int"),  # position coordinates
    ("robot", "int"),  # the plant's robot: ROBOT_PLANAR2, ROBOT_CARTESIAN
    ("robot_p", ("*",)),  # its parameters
    ("crobot", "int"),  # the controller's robot model
    ("crobot_p", ("*",)),
    ("same_robot", "bool"),  # the model is the plant's robot
    ("normal0", ("d",)),  # the surface at t = 0
    ("point0", ("d",)),
    ("radius", "float"),  # the tip radius
    ("k0", "float"),  # the stiffness at t = 0
    ("mu_c", "float"),  # the contact's force-law exponent
    ("events", ("*", "EV_LEN")),  # contact events, E_* columns
    ("fref", ("*", "term_len(1)")),  # reference terms, R_* columns
    ("pref", ("*", "term_len(m)")),
    ("gains", ("N_GAINS",)),  # controller.law's gains vector
    ("damping", ("n", "n")),  # D
    ("Gamma", (2,)),
    ("Gamma_n", ("d",)),
    ("supervised", "bool"),  # the supervised controller, with:
    ("cfg", ("N_CFG",)),  # its configuration vector
    ("tau_ctrl", ("n",)),  # its torque limits
    ("theta_ref", (2,)),
    ("sup0", ("SUP_HEAD + 2 * n",)),  # its initial memory
    ("sensed", "bool"),  # a Sensed wrapper, with:
    ("sp", ("N_SP",)),  # its sensor vector
    ("bursts", ("*", 2)),
    ("sensor_seed", "int"),
    ("delay", "int"),  # force delay, samples
    ("tau_act", ("n",)),  # actuator limits (Saturated; inf without)
    ("wrapped", "bool"),  # any sensor or actuator wrapper
    ("q0", ("n",)),  # the initial state
    ("qd0", ("n",)),
    ("theta0", (2,)),
    ("nhat0", ("d",)),
    ("dF0", "float"),
    ("n0", ("d",)),
    ("dt", "float"),  # sampled-data mode
    ("jitter", "float"),
    ("jitter_seed", "int"),
    ("duration", "float"),
    ("substeps", "int"),
    ("max_samples", "int"),  # an upper bound on the samples
    ("window", "int"),  # ring rows of the windowed metrics
    ("force_window", "float"),  # s, of max_rel_force_error_window
    ("force_band", "float"),  # metrics.FORCE_BAND, as data (see problem.compile_setup)
    ("tangential_band", "float"),
    ("divergence_speed", "float"),
)

# The state vector: the controller's estimates and the supervisor's memory; each entry starts
# at the problem field named third.
STATE = (
    ("theta_hat", (2,), "theta0"),
    ("n_hat", ("d",), "nhat0"),
    ("delta_F", (1,), "dF0"),
    ("sup", ("SUP_HEAD + 2 * n",), "sup0"),
)

# The record row: the series of a SimulationResult, by their names there.
COLUMNS = (
    ("t", (1,)),
    ("q", ("n",)),
    ("qd", ("n",)),
    ("p", ("m",)),
    ("f", (1,)),
    ("f_d", (1,)),
    ("p_d", ("m",)),
    ("e_tan", (1,)),
    ("theta_hat", (2,)),
    ("n_hat", ("d",)),
    ("delta_F", (1,)),
    ("u", ("n",)),
    ("V", (1,)),
    ("W", (1,)),
    ("n_s", ("d",)),
    ("theta", (2,)),
    ("status", (1,)),
    ("f_measured", (1,)),
)


# --- What the tables generate ----------------------------------------------------------------
_SCALARS = ("int", "bool", "float")
_SOURCES: dict[str, str] = {}


def _define(name: str, source: str, namespace: dict | None = None):
    """Define the generated function ``name`` in ``namespace`` (default: this module's; its
    source kept for tracebacks, ``inspect`` and :func:`generated_source`)."""
    namespace = globals() if namespace is None else namespace
    filename = f"<{namespace['__name__']}: generated {name}>"
    linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
    exec(compile(source, filename, "exec"), namespace)
    _SOURCES[name] = source
    return namespace[name]


def generated_source() -> str:
    """The source of every function generated from the tables."""
    return "\n\n".join(_SOURCES.values())


def _length(shape) -> str:
    """The number of entries of a (fixed) section shape, as an expression."""
    return " * ".join(f"({x})" if isinstance(x, str) and " " in x else str(x) for x in shape)


def _offsets(name: str, table, args: str, doc: str) -> str:
    """A function of the dimensions ``args`` returning the offset of each entry of ``table``
    (laid out one after the other from 0) and then the total length."""
    lines = [f"def {name}({args}):", f'    """{doc}"""', "    o0 = 0"]
    for i, row in enumerate(table):
        lines.append(f"    o{i + 1} = o{i} + {_length(row[1])}")
    lines.append("    return " + ", ".join(f"o{i}" for i in range(len(table) + 1)))
    return "\n".join(lines) + "\n"


def _header(table):
    """(name, kind, header slot, rows slot or None) of each field: a scalar's slot holds its
    value, a section's its offset, a counted section's second slot its rows."""
    fields, slot = [], 0
    for name, shape in table:
        if isinstance(shape, str):
            if shape not in _SCALARS:
                raise ValueError(f"{name}: a scalar is one of {_SCALARS}, got {shape!r}")
            fields.append((name, shape, slot, None))
            slot += 1
            continue
        if "*" in shape[1:]:
            raise ValueError(f"{name}: only the first dimension may be '*'")
        counted = shape[0] == "*"
        fields.append((name, shape, slot, slot + 1 if counted else None))
        slot += 2 if counted else 1
    return fields, slot


_FIELDS, N_HEADER = _header(PROBLEM)
for _name, _shape, _slot, _rows in _FIELDS:
    globals()[f"H_{_name.upper()}"] = _slot
    if _rows is not None:
        globals()[f"H_{_name.upper()}_ROWS"] = _rows
del _name, _shape, _slot, _rows
if len({f[0].upper() for f in _FIELDS}) != len(_FIELDS):
    raise ValueError("the problem fields' upper-case names must differ (they name H_* slots)")
if {f[0] for f in _FIELDS} & set(globals()):
    raise ValueError("a problem field shadows a name of this module that the shapes may use")

Problem = namedtuple("Problem", [f[0] for f in _FIELDS], module=__name__)


def _unpack_source() -> str:
    lines = [
        "def unpack(P):",
        '    """The problem vector\'s fields as a Problem: scalars, and views of the sections (no',
        '    copies). Generated from PROBLEM."""',
    ]
    for name, shape, slot, rows in _FIELDS:
        if isinstance(shape, str):
            read = {"int": "int(P[{}])", "bool": "P[{}] > 0.0", "float": "P[{}]"}[shape]
            lines.append(f"    {name} = {read.format(slot)}")
            continue
        lines.append(f"    o = int(P[{slot}])")
        dims = list(shape)
        if rows is not None:
            lines.append(f"    r = int(P[{rows}])")
            dims[0] = "r"
        view = f"P[o : o + {_length(dims)}]"
        if len(dims) > 1:
            view += ".reshape((" + ", ".join(str(x) for x in dims) + "))"
        lines.append(f"    {name} = {view}")
    lines.append("    return Problem(" + ", ".join(f[0] for f in _FIELDS) + ")")
    return "\n".join(lines) + "\n"


unpack = register_jitable(_define("unpack", _unpack_source()))


def _state_sources():
    problem = dict(PROBLEM)
    for name, shape, init in STATE:
        if problem.get(init) != shape and not (shape == (1,) and problem.get(init) == "float"):
            raise ValueError(f"state entry {name} {shape}: its initial field {init} is {problem.get(init)}")
    offsets = _offsets(
        "state_layout",
        STATE,
        "n, d",
        "Offsets of the state vector's entries (" + ", ".join(e[0] for e in STATE) + "), then its length.",
    )
    lines = [
        "def initial_state_into(pb, S):",
        '    """The initial state of the unpacked problem pb into S (state_len(pb.n, pb.d),)."""',
        "    n, d = pb.n, pb.d",
        "    " + ", ".join(f"o{i}" for i in range(len(STATE))) + ", _ = state_layout(n, d)",
    ]
    for i, (_, shape, init) in enumerate(STATE):
        if problem[init] == "float":
            lines.append(f"    S[o{i}] = pb.{init}")
        else:
            lines.append(f"    S[o{i} : o{i} + {_length(shape)}] = pb.{init}")
    return offsets, "\n".join(lines) + "\n"


_src_layout, _src_init = _state_sources()
state_layout = register_jitable(_define("state_layout", _src_layout))
initial_state_into = register_jitable(_define("initial_state_into", _src_init))


@register_jitable
def state_len(n, d):
    return state_layout(n, d)[-1]


def initial_state(P) -> np.ndarray:
    """The initial state vector of the problem vector P (as the loop starts it)."""
    pb = unpack(P)
    S = np.empty(state_len(pb.n, pb.d))
    initial_state_into(pb, S)
    return S


columns = register_jitable(
    _define(
        "columns",
        _offsets(
            "columns",
            COLUMNS,
            "n, m, d",
            "Column offsets of a record row: (" + ", ".join(c[0] for c in COLUMNS) + ", ncols).",
        ),
    )
)
