"""The generator of :mod:`._planar`: the kernels of ``controller/law.py`` (and ``simulation.py``'s
V) specialised to the planar arm as straight-line scalar code, for the vectorised loop.

The vectorised loop (:mod:`.lanes`) needs the law as arithmetic on scalars with selects and no
branches, calls or arrays (that is what LLVM vectorises across lanes). Rather than a second copy
written by hand, this module *runs* the array kernels themselves, in plain Python, on symbols:
every array entry is a :class:`_Sym` (n = m = d = 2, the plain controller's adapt = engage = 1
as constants), every arithmetic operation the kernel performs is recorded as one node, in the
order the kernel performs it, and every branch on data (a singular Jacobian, the projection
onto S, a zero column norm) is explored both ways, the two outcomes merged by a select. The
recorded nodes, written out one operation per line, are :mod:`._planar`: the same operations in
the same order as the compiled per-run loop, which inlines the kernels themselves.

The same tracing specialises the law to the 3-axis Cartesian robot (n = m = d = 3, J = I and
the robot's other constant entries as constants) for :mod:`.lanes_cart`: ``fast/_cart3.py``.

``python -m adaptive_contact.fast._specialise`` rewrites ``fast/_planar.py`` and
``fast/_cart3.py``; ``tests/test_layout.py`` checks that the checked-in files are what this
module generates.
"""

from __future__ import annotations

import math
import types
from pathlib import Path

import numpy as np

from .. import simulation
from ..controller import law

TARGET = Path(__file__).with_name("_planar.py")
CART_TARGET = Path(__file__).with_name("_cart3.py")


class _Sym:
    """A value of the traced kernel: a node of the :class:`_Tracer`'s graph."""

    __slots__ = ("tracer", "op", "args", "index")

    def __init__(self, tracer, op, args, index):
        self.tracer, self.op, self.args, self.index = tracer, op, args, index

    def _bin(self, op, other, swap=False):
        return self.tracer.node(op, (other, self) if swap else (self, other))

    def __add__(self, o):
        return self._bin("+", o)

    def __radd__(self, o):
        return self._bin("+", o, True)

    def __sub__(self, o):
        return self._bin("-", o)

    def __rsub__(self, o):
        return self._bin("-", o, True)

    def __mul__(self, o):
        return self._bin("*", o)

    def __rmul__(self, o):
        return self._bin("*", o, True)

    def __truediv__(self, o):
        return self._bin("/", o)

    def __rtruediv__(self, o):
        return self._bin("/", o, True)

    def __lt__(self, o):
        return self._bin("<", o)

    def __le__(self, o):
        return self._bin("<=", o)

    def __gt__(self, o):
        return self._bin(">", o)

    def __ge__(self, o):
        return self._bin(">=", o)

    def __eq__(self, o):
        return self._bin("==", o)

    def __ne__(self, o):
        return self._bin("!=", o)

    __hash__ = object.__hash__

    def __neg__(self):
        return self.tracer.node("neg", (self,))

    def __abs__(self):
        return self.tracer.node("abs", (self,))

    def sqrt(self):  # np.sqrt of an object calls its sqrt method
        return self.tracer.node("sqrt", (self,))

    def __bool__(self):
        return self.tracer.decide(self)

    def __pow__(self, o):
        raise TypeError("the specialiser does not trace **; make the kernel that uses it opaque")

    __rpow__ = __pow__


def _key(v):
    if isinstance(v, _Sym):
        return ("node", v.index)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise TypeError(f"the specialiser takes finite int and float constants, got {v!r}")
    return ("const", type(v).__name__, repr(v))


class _Tracer:
    """The graph of one specialisation: nodes hash-consed (an operation on the same operands is
    one node), and the decisions of the current run."""

    def __init__(self):
        self.nodes: list[_Sym] = []
        self._table: dict[tuple, _Sym] = {}
        self.forced: dict[int, bool] = {}
        self.free: list[_Sym] = []
        # (predicate on a comparison, the value it is taken to have)
        self.assumptions: list[tuple] = []

    def node(self, op, args):
        key = (op, *map(_key, args))
        found = self._table.get(key)
        if found is None:
            found = _Sym(self, op, tuple(args), len(self.nodes))
            self.nodes.append(found)
            self._table[key] = found
        return found

    def arg(self, name):
        """The input ``name`` of the generated function."""
        key = ("arg", name)
        if key not in self._table:
            self._table[key] = _Sym(self, "arg", (name,), len(self.nodes))
            self.nodes.append(self._table[key])
        return self._table[key]

    def call(self, name, args, n_out):
        """An opaque call of the kernel ``name`` (emitted as a call) with n_out results."""
        c = self.node("call:" + name, args)
        return tuple(self.node("item", (c, i)) for i in range(n_out))

    def select(self, cond, a, b):
        if a is b or (not isinstance(a, _Sym) and not isinstance(b, _Sym) and _key(a) == _key(b)):
            return a
        return self.node("select", (cond, a, b))

    def decide(self, cond):
        if not isinstance(cond, _Sym) or cond.op not in ("<", "<=", ">", ">=", "==", "!="):
            raise TypeError("the specialiser branches on comparisons only")
        for holds, value in self.assumptions:
            if holds(cond):
                return value
        if cond.index not in self.forced:
            self.forced[cond.index] = True
            self.free.append(cond)
        return self.forced[cond.index]

    def explore(self, run):
        """The outputs of ``run()`` (a tuple of values) over every path of the data branches
        first met inside it, merged by selects: each such branch is taken both ways. Branches
        decided before the call keep their decision."""
        outer_forced, outer_free = self.forced, self.free

        def paths(forced):
            self.forced, self.free = dict(forced), []
            outputs = tuple(run())
            if not self.free:
                return outputs
            cond = self.free[0]
            yes = paths({**forced, cond.index: True})
            no = paths({**forced, cond.index: False})
            return tuple(self.select(cond, a, b) for a, b in zip(yes, no, strict=True))

        try:
            return paths(outer_forced)
        finally:
            self.forced, self.free = outer_forced, outer_free

    def merged(self, kernel):
        """``kernel`` with its data branches merged where it returns: its return value and
        what it writes into its array arguments are selects over both ways of each branch (so
        that the code after the call is traced once, not once per path)."""

        def call(*args):
            arrays = [a for a in args if isinstance(a, np.ndarray)]
            before = [a.copy() for a in arrays]

            def run():
                for a, b in zip(arrays, before, strict=True):
                    a[...] = b
                return (kernel(*args), *[x for a in arrays for x in a.ravel()])

            ret, *cells = self.explore(run)
            for a in arrays:
                flat = a.reshape(-1)
                flat[:], cells = cells[: flat.size], cells[flat.size :]
            return ret

        return call

    def kernel(self, fn, opaque=(), merged=()):
        """fn run with the kernels it calls by the names in ``opaque`` (name: number of results)
        emitted as calls, and those in ``merged`` wrapped by :meth:`merged`."""
        env = dict(fn.__globals__)
        for name, n_out in dict(opaque).items():
            env[name] = lambda *args, _name=name, _n=n_out: self.call(_name, args, _n)
        for name in merged:
            env[name] = self.merged(types.FunctionType(env[name].__code__, env))
        return types.FunctionType(fn.__code__, env)


def _const(v):
    _key(v)  # checks it
    return repr(v)


def _unpack(names, value):
    line = f"    {', '.join(names)} = {value}"
    if len(line) <= 110:
        return [line]
    return ["    (", *[f"        {nm}," for nm in names], f"    ) = {value}"]


def _emit_function(tracer, name, params, outputs, doc, out_names):
    """The source of one generated function: params ((name, None) for a scalar, (name, names)
    for a tuple of scalars, as the array kernel's arguments) in, one operation per line, the
    outputs returned as a tuple."""
    live, stack = set(), [o for o in outputs if isinstance(o, _Sym)]
    while stack:
        v = stack.pop()
        if v.index in live:
            continue
        live.add(v.index)
        stack.extend(a for a in v.args if isinstance(a, _Sym))
    names: dict[int, str] = {}
    body: list[str] = []
    count = 0

    def ref(v):
        return names[v.index] if isinstance(v, _Sym) else _const(v)

    unop = {"neg": "-{}", "abs": "abs({})", "sqrt": "np.sqrt({})"}
    for v in tracer.nodes:
        if v.index not in live or v.op == "item":
            continue
        if v.op == "arg":
            names[v.index] = v.args[0]
            continue
        if v.op.startswith("call:"):
            items = [u for u in tracer.nodes if u.op == "item" and u.args[0] is v]
            for u in items:
                names[u.index] = f"t{count}"
                count += 1
            targets = ", ".join(names[u.index] for u in items)
            body.append(f"{targets} = {v.op[5:]}({', '.join(ref(a) for a in v.args)})")
            continue
        names[v.index] = f"t{count}"
        count += 1
        if v.op in unop:
            expr = unop[v.op].format(ref(v.args[0]))
        elif v.op == "select":
            expr = f"{ref(v.args[1])} if {ref(v.args[0])} else {ref(v.args[2])}"
        else:
            expr = f"{ref(v.args[0])} {v.op} {ref(v.args[1])}"
        body.append(f"{names[v.index]} = {expr}")
    lines = ['@register_jitable(inline="always")', f"def {name}("]
    lines += [f"    {p}," for p, _ in params]
    returns = f"    Returns ({', '.join(out_names)})."
    if len(returns) > 110:
        returns = returns.replace(", dF_dot, ", ",\n    dF_dot, ")
    lines += ["):", f'    """{doc}', "", returns, '    """']
    for p, entries in params:
        if entries is not None:
            lines += _unpack(entries, p)
    lines += [f"    {b}" for b in body]
    lines += [
        "    return (",
        *[f"        {ref(o)},  # {n}" for o, n in zip(outputs, out_names, strict=True)],
        "    )",
    ]
    return "\n".join(lines)


def _objects(tracer, shape, entries):
    """An object array of ``shape``: each entry the input of that name, or a constant."""
    a = np.empty(shape, dtype=object)
    for i, e in enumerate(entries):
        a.reshape(-1)[i] = tracer.arg(e) if isinstance(e, str) else e
    return a


def _is_singular_test(cond):
    """Whether cond is the law's test jm < SINGULARITY_TOL."""
    tol = cond.args[1]
    return cond.op == "<" and not isinstance(tol, _Sym) and tol == law.SINGULARITY_TOL


# The generated functions' parameters: (name, None) for a scalar, (name, names) for a tuple of
# scalars; the traced kernel gets each as its array (of the shape given in the builder). The names
# follow one pattern in every dimension (qd1 ... qdn, nh0 ... nh{d-1}, D00 ... row-major).
def _vec(stem, k, start=0):
    return tuple(f"{stem}{i + start}" for i in range(k))


def _refs_names(m):
    return ("fd", "fd_dot", "fd_ddot", *_vec("pd", m), *_vec("pdd", m), *_vec("pddd", m))


def _matrix(stem, n):
    return tuple(f"{stem}{i}{j}" for i in range(n) for j in range(n))


class _Robot:
    """One specialisation's robot: its n (= m = d), the names of its terms (the generated law's
    first parameter) and how they fill the kernel's (M, C, g, p, J, Jdot), with the robot's
    constant entries as constants."""

    def __init__(self, name, n, terms, arrays, lyapunov_M, what):
        self.name, self.n, self.terms, self.arrays, self.lyapunov_M, self.what = (
            name,
            n,
            terms,
            arrays,
            lyapunov_M,
            what,
        )


_PLANAR_TERMS = ("M00", "M01", "M11", "C00", "C01", "C10", "g1", "g2", "px", "py")
_PLANAR_TERMS += ("J00", "J01", "J10", "J11", "Jd00", "Jd01", "Jd10", "Jd11")
PLANAR = _Robot(
    "planar",
    2,
    _PLANAR_TERMS,
    lambda tracer: (
        _objects(tracer, (2, 2), ("M00", "M01", "M01", "M11")),
        _objects(tracer, (2, 2), ("C00", "C01", "C10", 0.0)),
        _objects(tracer, 2, ("g1", "g2")),
        _objects(tracer, 2, ("px", "py")),
        _objects(tracer, (2, 2), ("J00", "J01", "J10", "J11")),
        _objects(tracer, (2, 2), ("Jd00", "Jd01", "Jd10", "Jd11")),
    ),
    ("M", ((2, 2), ("M00", "M01", "M01", "M11")), ("M00", "M01", "M11")),
    "the planar arm (n = m = d = 2)",
)
# robots.kernels.cartesian_terms_into for n = 3: M = diag(masses), C = 0, g = (0, 0, m3 g0),
# J = I, Jdot = 0; the zeros and ones are the constants the per-run loop multiplies by.
_EYE3 = tuple(1.0 if i == j else 0.0 for i in range(3) for j in range(3))
CARTESIAN3 = _Robot(
    "cart3",
    3,
    ("m1", "m2", "m3", "g3", "px", "py", "pz"),
    lambda tracer: (
        _objects(tracer, (3, 3), ("m1", 0.0, 0.0, 0.0, "m2", 0.0, 0.0, 0.0, "m3")),
        _objects(tracer, (3, 3), (0.0,) * 9),
        _objects(tracer, 3, (0.0, 0.0, "g3")),
        _objects(tracer, 3, ("px", "py", "pz")),
        _objects(tracer, (3, 3), _EYE3),
        _objects(tracer, (3, 3), (0.0,) * 9),
    ),
    ("M", ((3, 3), ("m1", 0.0, 0.0, 0.0, "m2", 0.0, 0.0, 0.0, "m3")), ("m1", "m2", "m3")),
    "the 3-axis Cartesian robot (n = m = d = 3)",
)


def _law_params(robot):
    n = robot.n
    return (
        ("terms", robot.terms),
        ("qd", _vec("qd", n, 1)),
        ("f", None),
        ("refs", _refs_names(n)),
        ("theta_hat", ("th0", "th1")),
        ("n_hat_s", _vec("nh", n)),
        ("delta_F", None),
        ("n0", _vec("n0", n)),
        ("gains", ("alpha", "beta", "gamma", "k_f", "eps", "mu", "r")),
        ("D", _matrix("D", n)),
        ("Gamma", ("G0", "G1")),
        ("Gamma_n", _vec("Gn", n)),
    )


def _euler_params(d):
    return (
        ("theta_hat", ("th0", "th1")),
        ("n_hat_s", _vec("nh", d)),
        ("delta_F", None),
        ("theta_hat_dot", ("thd0", "thd1")),
        ("n_hat_s_dot", _vec("nd", d)),
        ("delta_F_dot", None),
        ("dt", None),
        ("n0", _vec("n0", d)),
        ("Gamma_n", _vec("Gn", d)),
        ("epsilon", None),
    )


def _lyapunov_params(robot):
    n = robot.n
    return (
        ("s", _vec("s", n)),
        ("M", robot.lyapunov_M[2]),
        ("D", _matrix("D", n)),
        ("Gamma", ("G0", "G1")),
        ("Gamma_n", _vec("Gn", n)),
        ("n_s", _vec("ns", n)),
        ("n_hat", _vec("nh", n)),
        ("theta", ("tht0", "tht1")),
        ("theta_hat", ("th0", "th1")),
        ("delta_F", None),
        ("delta_x", None),
        ("df", None),
        ("I_pot", None),
        ("kp", None),
        ("beta", None),
        ("gamma", None),
    )


def _inputs(tracer, params, shapes):
    """The traced kernel's argument for each parameter: a symbol, or an object array of its
    entries (in the shape ``shapes`` gives, default flat; ``shapes`` may also rearrange them)."""
    out = {}
    for name, entries in params:
        if entries is None:
            out[name] = tracer.arg(name)
            continue
        shape, entries = shapes.get(name, (len(entries), entries))
        out[name] = _objects(tracer, shape, entries)
    return out


def _law(tracer, blended=False, robot=PLANAR):
    """law.adaptive_law_into for the robot: the plain controller (adapt = engage = 1,
    v_approach = 0), or with ``blended`` the supervised one (adapt, engage and v_approach inputs,
    and the singular branch traced: the supervisor turns a singular J into a fault)."""
    kernel = tracer.kernel(
        law.adaptive_law_into,
        opaque={"force_shape": 3},
        merged=("jacobian_measure_into", "project_rate_into"),
    )
    if not blended:
        # The plain controller stops at a singular Jacobian (the vectorised loop stops the lane
        # before it uses the law's outputs), so the law's singular branch is not traced.
        tracer.assumptions.append((_is_singular_test, False))
    n = robot.n
    law_params = _law_params(robot)
    params = law_params + ((("adapt", None), ("engage", None), ("v_approach", None)) if blended else ())

    def run():
        x = _inputs(tracer, params, {"D": ((n, n), _matrix("D", n))})
        terms = robot.arrays(tracer)
        r = x["refs"]
        refs = (r[0], r[1], r[2], r[3 : 3 + n], r[3 + n : 3 + 2 * n], r[3 + 2 * n : 3 + 3 * n])
        out = (
            np.empty(n, dtype=object),
            np.empty(2, dtype=object),
            *(np.empty(n, dtype=object) for _ in range(4)),
        )
        work = np.empty(law.law_work_shape(n, n), dtype=object)
        rest = [x[name] for name, _ in law_params[4:]]
        blend = (x["adapt"], x["engage"], x["v_approach"]) if blended else (1.0, 1.0, 0.0)
        dF_dot, jm = kernel(out, work, terms, x["qd"], x["f"], refs, *rest, *blend, law.square_resolution(n))
        u, th_dot, n_dot, s, prd, prdd = out
        return (*u, *th_dot, *n_dot, dF_dot, *s, *prd, *prdd, jm)

    outs = (*_vec("u", n, 1), "thd0", "thd1", *_vec("nd", n), "dF_dot", *_vec("s", n), *_vec("prd", n))
    outs += (*_vec("prdd", n), "jm")
    if blended and robot is PLANAR:
        doc = (
            "law.adaptive_law_into for the planar arm (n = m = d = 2) and the supervised controller\n"
            "    (adapt, engage, v_approach as safety.supervised_step_into passes them), on tuples of\n"
            "    scalars as :func:`adaptive_law_planar`; a singular J gives zero joint rates, as there."
        )
        return f"adaptive_law_{robot.name}_blended", params, tracer.explore(run), doc, outs
    if blended:
        doc = (
            f"law.adaptive_law_into for {robot.what} and the supervised\n"
            "    controller (adapt, engage, v_approach as safety.supervised_step_into passes them), on\n"
            "    tuples of scalars as :func:`adaptive_law_cart3`."
        )
        return f"adaptive_law_{robot.name}_blended", params, tracer.explore(run), doc, outs
    if robot is PLANAR:
        doc = (
            "law.adaptive_law_into for the planar arm (n = m = d = 2) and the plain controller\n"
            "    (adapt = engage = 1), on tuples of scalars: terms as robots.kernels.planar2_terms_cs\n"
            "    returns them (M10 = M01, C11 = 0), refs = (f_d, f_d', f_d'', p_d, p_d', p_d''), D\n"
            "    row-major. Not for a singular J (jm < SINGULARITY_TOL): the outputs but jm are then void."
        )
    else:
        doc = (
            f"law.adaptive_law_into for {robot.what} and the plain\n"
            "    controller (adapt = engage = 1), on tuples of scalars: terms = (m1, m2, m3, m3 g0, p),\n"
            "    the entries of robots.kernels.cartesian_terms_into that are not constants; refs =\n"
            "    (f_d, f_d', f_d'', p_d, p_d', p_d''), D row-major. J = I is never singular."
        )
    return f"adaptive_law_{robot.name}", law_params, tracer.explore(run), doc, outs


def _law_blended(tracer):
    return _law(tracer, blended=True)


def _euler(tracer, d=2, name="euler_update_planar"):
    """law.euler_update_into for d = 2 (or d)."""
    kernel = tracer.kernel(law.euler_update_into, merged=("project_estimate_into",))
    params = _euler_params(d)

    def run():
        x = _inputs(tracer, params, {})
        th, nh = np.empty(2, dtype=object), np.empty(d, dtype=object)
        dF = kernel(*x.values(), th, nh)
        return (*th, *nh, dF)

    doc = f"law.euler_update_into for d = {d}, on tuples of scalars: the estimates after a step of dt."
    return name, params, tracer.explore(run), doc, ("th0", "th1", *_vec("nh", d), "dF")


def _lyapunov(tracer, robot=PLANAR):
    """simulation.lyapunov_terms for the robot (n = d)."""
    n = robot.n
    shapes = {"M": robot.lyapunov_M[1], "D": ((n, n), _matrix("D", n))}
    params = _lyapunov_params(robot)

    def run():
        return simulation.lyapunov_terms(*_inputs(tracer, params, shapes).values(), True)

    if robot is PLANAR:
        doc = (
            "simulation.lyapunov_terms for n = d = 2, on tuples of scalars (M = (M00, M01, M11)):\n"
            "    V of eq (29) and W of eq (30)."
        )
    else:
        doc = (
            f"simulation.lyapunov_terms for {robot.what}, on tuples of scalars\n"
            "    (M = (m1, m2, m3), the diagonal): V of eq (29) and W of eq (30)."
        )
    return f"lyapunov_{robot.name}", params, tracer.explore(run), doc, ("V", "W")


HEADER = '''"""GENERATED by ``python -m adaptive_contact.fast._specialise``: do not edit.

The kernels of ``controller/law.py`` and ``simulation.lyapunov_terms`` specialised to the planar
arm (n = m = d = 2) as straight-line scalar code, one operation per line in the order the array
kernels perform them, each branch on data a select: what the vectorised loop (:mod:`.lanes`)
inlines into its lane loop. See :mod:`._specialise` for how; ``tests/test_layout.py`` checks that
this file is up to date with the kernels.
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable

from ..controller.law import force_shape
'''


CART_HEADER = HEADER.replace(
    """specialised to the planar
arm (n = m = d = 2) as straight-line scalar code, one operation per line in the order the array
kernels perform them, each branch on data a select: what the vectorised loop (:mod:`.lanes`)
inlines""",
    """specialised to the 3-axis
Cartesian robot (n = m = d = 3) as straight-line scalar code, one operation per line in the order
the array kernels perform them, each branch on data a select: what the vectorised loop
(:mod:`.lanes_cart`) inlines""",
).replace(
    "for how; ``tests/test_layout.py`` checks that\nthis file",
    "for how;\n``tests/test_layout.py`` checks that this file",
)
assert CART_HEADER != HEADER


def _cart_law(tracer):
    return _law(tracer, robot=CARTESIAN3)


def _cart_law_blended(tracer):
    return _law(tracer, blended=True, robot=CARTESIAN3)


def _cart_euler(tracer):
    return _euler(tracer, 3, "euler_update_cart3")


def _cart_lyapunov(tracer):
    return _lyapunov(tracer, CARTESIAN3)


def _cart_solve(tracer):
    """law.solve_into (Cramer's rule, n = 3) on the Cartesian robot's M = diag(m1, m2, m3): the
    plant's qdd = M^-1 rhs."""
    params = (("M", ("m1", "m2", "m3")), ("rhs", ("r1", "r2", "r3")))

    def run():
        A = _objects(tracer, (3, 3), ("m1", 0.0, 0.0, 0.0, "m2", 0.0, 0.0, 0.0, "m3"))
        x = np.empty(3, dtype=object)
        law.solve_into(A, _objects(tracer, 3, ("r1", "r2", "r3")), x, None)
        return tuple(x)

    doc = (
        "law.solve_into for the 3-axis Cartesian robot's M = diag(m1, m2, m3) (the zeros as\n"
        "    constants): x = M^-1 rhs, on tuples of scalars."
    )
    return "solve_cart3", params, tracer.explore(run), doc, ("x0", "x1", "x2")


def source(robot=PLANAR) -> str:
    """The text of ``fast/_planar.py`` (or, for CARTESIAN3, ``fast/_cart3.py``)."""
    if robot is PLANAR:
        parts, builds = [HEADER], (_law, _law_blended, _euler, _lyapunov)
    else:
        parts, builds = (
            [CART_HEADER],
            (_cart_law, _cart_law_blended, _cart_euler, _cart_lyapunov, _cart_solve),
        )
    for build in builds:
        tracer = _Tracer()
        name, params, outputs, doc, out_names = build(tracer)
        parts.append(_emit_function(tracer, name, params, outputs, doc, out_names))
    return "\n\n\n".join(part.strip("\n") for part in parts) + "\n"


def main() -> None:
    for target, robot in ((TARGET, PLANAR), (CART_TARGET, CARTESIAN3)):
        target.write_text(source(robot))
        print(f"wrote {target}")


if __name__ == "__main__":
    main()
