"""The compiled loops' flat layouts (fast/layout.py) and the planar kernels generated for the
vectorised loop (fast/_specialise.py -> fast/_planar.py). Plain Python: nothing here compiles."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import adaptive_contact as ac
from adaptive_contact import simulation
from adaptive_contact.controller import law
from adaptive_contact.fast import (
    FastUnsupported,
    _cart3,
    _planar,
    _specialise,
    compile_setup,
    compile_setups,
    packing,
)
from adaptive_contact.fast import layout as L
from adaptive_contact.robots import CartesianRobot, PlanarTwoLink


def _fields(rng, n=3, m=3, d=2, rows=None):
    """Random values for every field of layout.PROBLEM (counted sections with ``rows`` rows)."""
    rows = {} if rows is None else rows
    dims = {"n": n, "m": m, "d": d}
    out = {}
    for name, shape in L.PROBLEM:
        if shape == "int":
            out[name] = dims.get(name, int(rng.integers(-(2**40), 2**40)))
        elif shape == "bool":
            out[name] = bool(rng.integers(2))
        elif shape == "float":
            out[name] = float(rng.standard_normal())
        else:
            want = [rows.get(name, int(rng.integers(0, 4))) if x == "*" else x for x in shape]
            want = [eval(x, vars(L), dims) if isinstance(x, str) else x for x in want]
            out[name] = rng.standard_normal(want)
    return out


def _sections(P):
    """(offset, length) of every section of the problem vector P."""
    out = {}
    for name, shape, slot, _ in L._FIELDS:
        if not isinstance(shape, str):
            out[name] = (int(P[slot]), getattr(L.unpack(P), name).size)
    return out


@pytest.mark.parametrize("dims", [(2, 2, 2), (3, 3, 3), (4, 4, 3), (1, 1, 1)])
def test_pack_then_unpack_gives_every_field_back(dims):
    rng = np.random.default_rng(sum(dims))
    fields = _fields(rng, *dims)
    pb = L.unpack(packing.pack_problem(**fields))
    assert pb._fields == tuple(name for name, _ in L.PROBLEM)
    for (name, shape), got in zip(L.PROBLEM, pb, strict=True):
        want = fields[name]
        if isinstance(shape, str):
            kinds = {"int": int, "bool": (bool, np.bool_), "float": (float, np.floating)}
            assert got == want and isinstance(got, kinds[shape]), name
        else:
            assert got.shape == np.shape(want), name
            np.testing.assert_array_equal(got, want, err_msg=name)


def test_the_header_slots_and_the_sections_tile_the_problem_vector():
    rng = np.random.default_rng(7)
    P = packing.pack_problem(**_fields(rng, rows={"events": 3, "fref": 0, "robot_p": 11}))
    slots = [s for _, _, s, r in L._FIELDS] + [r for _, _, _, r in L._FIELDS if r is not None]
    assert sorted(slots) == list(range(L.N_HEADER))
    for name, _, slot, rows in L._FIELDS:
        assert getattr(L, f"H_{name.upper()}") == slot
        if rows is not None:
            assert getattr(L, f"H_{name.upper()}_ROWS") == rows
    spans = sorted(_sections(P).values())
    ends = [L.N_HEADER] + [o + k for o, k in spans]
    assert [o for o, _ in spans] == ends[:-1]  # each section starts where the previous ends
    assert ends[-1] == P.size


def test_the_unpacked_sections_are_views_of_the_vector():
    P = packing.pack_problem(**_fields(np.random.default_rng(3)))
    pb = L.unpack(P)
    for name, shape in L.PROBLEM:
        if not isinstance(shape, str):
            view = getattr(pb, name)
            assert view.size == 0 or np.shares_memory(view, P), name


def test_the_packer_refuses_what_the_table_does_not_say():
    fields = _fields(np.random.default_rng(1))
    with pytest.raises(TypeError, match="missing 1 required keyword-only argument: 'dt'"):
        packing.pack_problem(**{k: v for k, v in fields.items() if k != "dt"})
    with pytest.raises(TypeError, match="unexpected keyword argument 'extra'"):
        packing.pack_problem(**fields, extra=1.0)
    with pytest.raises(ValueError, match="damping"):
        packing.pack_problem(**{**fields, "damping": np.zeros(5)})
    with pytest.raises(ValueError, match="events"):
        packing.pack_problem(**{**fields, "events": np.zeros((2, L.EV_LEN + 1))})
    for bad in (0.5, 2.0**53, np.inf, None):
        with pytest.raises(ValueError, match="sensor_seed"):
            packing.pack_problem(**{**fields, "sensor_seed": bad})
    for bad in (None, "abc"):  # (numpy would read None as NaN)
        with pytest.raises(ValueError, match=f"dt: {bad!r} is not a number"):
            packing.pack_problem(**{**fields, "dt": bad})
    assert np.isnan(packing.pack_problem(**{**fields, "dt": np.nan})[L.H_DT])


@pytest.mark.parametrize("dims", [(2, 2), (3, 3), (4, 3)])
def test_state_and_record_offsets_are_contiguous(dims):
    n, d = dims
    m = n
    for table, offsets in ((L.STATE, L.state_layout(n, d)), (L.COLUMNS, L.columns(n, m, d))):
        assert len(offsets) == len(table) + 1 and offsets[0] == 0
        for row, start, end in zip(table, offsets, offsets[1:], strict=False):
            size = int(
                np.prod(
                    [eval(x, vars(L), {"n": n, "m": m, "d": d}) if isinstance(x, str) else x for x in row[1]]
                )
            )
            assert end - start == size >= 1, row[0]
    assert L.state_len(n, d) == L.state_layout(n, d)[-1] == 3 + d + L.SUP_HEAD + 2 * n


def test_the_initial_state_is_the_problems_initial_estimates():
    fields = _fields(np.random.default_rng(11), 3, 3, 3)
    S = L.initial_state(packing.pack_problem(**fields))
    offsets = L.state_layout(3, 3)
    for (name, _, init), start, end in zip(L.STATE, offsets, offsets[1:], strict=False):
        np.testing.assert_array_equal(S[start:end], np.ravel(fields[init]), err_msg=name)


def test_compile_setup_packs_the_setup():
    setup = ac.build(ac.load_scenario("paper"))
    prob = compile_setup(setup, ac.SampledData(1000.0))
    pb = L.unpack(prob.vector)
    assert (pb.n, pb.m, pb.d) == (prob.n, prob.m, prob.d) == (2, 2, 2)
    np.testing.assert_array_equal(pb.q0, setup.initial.q)
    np.testing.assert_array_equal(pb.damping, setup.controller.gains.D)
    np.testing.assert_array_equal(pb.normal0, setup.plant.contact.surface.normal)
    assert pb.dt == 1e-3 and pb.max_samples == prob.max_samples and prob.ncols == L.columns(2, 2, 2)[-1]


def test_the_problem_row_of_a_set_up_lists_the_fields_in_the_tables_order():
    """fast.problem builds its row as a tuple of locals named as PROBLEM's fields (a keyword call
    of 49 fields costs more than the rest of the row): the names, read from the source, are the
    table's, in its order."""
    import ast
    import inspect
    import textwrap

    from adaptive_contact.fast import problem

    tree = ast.parse(textwrap.dedent(inspect.getsource(problem._problem_row)))
    rows = [
        node.value
        for node in ast.walk(tree)
        if isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] == ["row"]
    ]
    assert len(rows) == 1 and isinstance(rows[0], ast.Tuple)
    assert all(isinstance(e, ast.Name) for e in rows[0].elts)
    assert tuple(e.id for e in rows[0].elts) == packing._NAMES


def _shipped_setups():
    """Every shipped scenario in sampled-data mode, and the cells of every shipped campaign."""
    from adaptive_contact.batch import build_variant
    from adaptive_contact.campaign import expand, load_campaign, shipped_campaigns

    setups = [
        ac.build(ac.load_scenario(name, {"simulation.mode": "sampled"})) for name in ac.shipped_scenarios()
    ]
    for name in shipped_campaigns():
        camp = load_campaign(name)
        setups += [build_variant(camp.base_raw, {**camp.fixed, **v.overrides}) for v in expand(camp)]
    return [s for s in setups if isinstance(s.mode, ac.SampledData)]


def test_packing_many_rows_gives_each_rows_own_vector():
    """pack_rows of rows that differ in every dimension, in counted rows, and that share some
    objects equals packing each row alone, bit for bit."""
    rng = np.random.default_rng(5)
    shared = _fields(rng, 2, 2, 2)
    rows = [
        packing.problem_row(**_fields(rng, *dims, rows=rows))
        for dims, rows in (
            ((2, 2, 2), {"events": 1, "fref": 1, "robot_p": 11}),
            ((2, 2, 2), {"events": 1, "fref": 1, "robot_p": 11}),
            ((3, 3, 3), {"events": 0, "fref": 2, "robot_p": 7}),
            ((2, 2, 2), {"events": 2, "fref": 1, "robot_p": 11}),
        )
    ]
    rows += [packing.problem_row(**shared)] * 3  # one object in every field of these rows
    rows.append(
        packing.problem_row(**{**shared, "damping": shared["damping"].ravel(), "q0": list(shared["q0"])})
    )
    got = packing.pack_rows(rows)
    assert len(got) == len(rows)
    for row, vec in zip(rows, got, strict=True):
        alone = packing.pack_problem(**dict(zip(packing._NAMES, row, strict=True)))
        assert vec.shape == alone.shape and vec.tobytes() == alone.tobytes()
    assert packing.pack_rows([]) == []


def test_a_bad_row_is_named_and_leaves_the_others_packed():
    rng = np.random.default_rng(9)
    good = _fields(rng, 2, 2, 2)
    with pytest.raises(ValueError, match="sensor_seed"):
        packing.pack_rows([packing.problem_row(**good), packing.problem_row(**{**good, "sensor_seed": 0.5})])
    with pytest.raises(ValueError, match="damping"):
        packing.pack_rows(
            [packing.problem_row(**good), packing.problem_row(**{**good, "damping": np.zeros(5)})]
        )
    setup = ac.build(ac.load_scenario("paper", {"simulation.mode": "sampled"}))
    bad = dataclasses.replace(setup, initial=dataclasses.replace(setup.initial, q=np.zeros(3)))
    probs = compile_setups([setup, bad, setup])
    assert isinstance(probs[1], FastUnsupported) and "initial q, qd need 2 entries" in str(probs[1])
    assert probs[0].vector.tobytes() == probs[2].vector.tobytes() == compile_setup(setup).vector.tobytes()


def test_compile_setups_packs_every_shipped_set_up_as_compile_setup_does():
    setups = _shipped_setups()
    together = compile_setups(setups)
    for setup, prob in zip(setups, together, strict=True):
        try:
            alone = compile_setup(setup)
        except Exception as exc:  # the URDF arms: the same error, in its place
            assert type(prob) is type(exc) and str(prob) == str(exc)
            continue
        assert prob.vector.tobytes() == alone.vector.tobytes(), setup.scenario.name
        assert (prob.n, prob.m, prob.d, prob.max_samples, prob.sensed, prob.supervised) == (
            alone.n,
            alone.m,
            alone.d,
            alone.max_samples,
            alone.sensed,
            alone.supervised,
        )
        assert prob.meta == alone.meta


# --- The planar kernels of the vectorised loop --------------------------------------------------
def test_the_generated_planar_kernels_are_up_to_date():
    """fast/_planar.py is what fast/_specialise.py makes of the kernels now; if this fails,
    regenerate it: python -m adaptive_contact.fast._specialise"""
    assert _specialise.TARGET.read_text() == _specialise.source()


def _law_inputs(rng, project):
    """Random inputs of the planar law; ``project``: n0^T n_hat <= eps, the projection's side."""
    q, qd = rng.uniform(0.3, 1.2, 2), rng.standard_normal(2)
    terms = PlanarTwoLink().terms(q, qd)
    nh = rng.standard_normal(2)
    n0 = nh / np.linalg.norm(nh) if not project else np.array([nh[1], -nh[0]]) / np.linalg.norm(nh)
    gains = np.abs(rng.standard_normal(law.N_GAINS)) + 0.1
    gains[law.MU] = 1.0 if rng.integers(2) else 1.3
    gains[law.EPSILON] = 0.2
    return dict(
        terms=terms,
        qd=qd,
        f=abs(rng.standard_normal()) * 10,
        refs=(5.0 + rng.random(), rng.standard_normal(), rng.standard_normal(), *rng.standard_normal((3, 2))),
        theta=rng.standard_normal(2),
        nh=nh,
        dF=rng.standard_normal(),
        n0=n0,
        gains=gains,
        D=rng.standard_normal((2, 2)),
        Gamma=np.abs(rng.standard_normal(2)) + 0.1,
        Gamma_n=np.abs(rng.standard_normal(2)) + 0.1,
    )


def _t(a):
    return tuple(np.ravel(a))


@pytest.mark.parametrize("seed", range(12))
def test_the_planar_kernels_compute_what_the_array_kernels_compute(seed):
    """Bit for bit: the same operations in the same order (half the cases on S's boundary)."""
    rng = np.random.default_rng(seed)
    x = _law_inputs(rng, project=seed % 2 == 1)
    M, C, g, p, J, Jdot = x["terms"]
    out = (np.empty(2), np.empty(2), np.empty(2), np.empty(2), np.empty(2), np.empty(2))
    work = np.empty(law.law_work_shape(2, 2))
    args = (x["theta"], x["nh"], x["dF"], x["n0"], x["gains"], x["D"], x["Gamma"], x["Gamma_n"])
    dF_dot, jm = law.adaptive_law_into(
        out, work, x["terms"], x["qd"], x["f"], x["refs"], *args, 1.0, 1.0, 0.0, law.square_resolution(2)
    )
    assert jm >= law.SINGULARITY_TOL
    terms = (M[0, 0], M[0, 1], M[1, 1], C[0, 0], C[0, 1], C[1, 0], *g, *p, *_t(J), *_t(Jdot))
    got = _planar.adaptive_law_planar(
        terms,
        _t(x["qd"]),
        x["f"],
        tuple(np.concatenate([np.ravel(r) for r in x["refs"]])),
        *[v if np.ndim(v) == 0 else _t(v) for v in args],
    )
    u, th_dot, n_dot, s, prd, prdd = out
    assert got == (*u, *th_dot, *n_dot, dF_dot, *s, *prd, *prdd, jm)

    th, nh = np.empty(2), np.empty(2)
    eps, dt = x["gains"][law.EPSILON], 1e-3 if seed < 6 else 0.5  # a long step leaves S
    update = (x["theta"], x["nh"], x["dF"], th_dot, n_dot, dF_dot, dt, x["n0"], x["Gamma_n"], eps)
    dF = law.euler_update_into(*update, th, nh)
    got = _planar.euler_update_planar(*[v if np.ndim(v) == 0 else _t(v) for v in update])
    assert got == (*th, *nh, dF)

    ns, tht = rng.standard_normal(2), rng.standard_normal(2)
    scalars = tuple(rng.standard_normal(6))  # delta_x, df, I_pot, kp, beta, gamma
    vectors = (x["D"], x["Gamma"], x["Gamma_n"], ns, x["nh"], tht, x["theta"])
    want = simulation.lyapunov_terms(s, M, *vectors, x["dF"], *scalars, True)
    got = _planar.lyapunov_planar(_t(s), (M[0, 0], M[0, 1], M[1, 1]), *map(_t, vectors), x["dF"], *scalars)
    assert got == tuple(want)


@pytest.mark.parametrize("seed", range(8))
def test_the_blended_planar_law_computes_what_the_supervised_step_computes(seed):
    """adaptive_law_planar_blended against law.adaptive_law_into with the supervisor's adapt,
    engage and approach speed, bit for bit: frozen adaptation, blending, a singular J."""
    rng = np.random.default_rng(100 + seed)
    x = _law_inputs(rng, project=seed % 2 == 1)
    adapt, engage = (1.0, 1.0) if seed < 2 else (float(seed % 3 == 0), (0.0, 0.4, 1.0)[seed % 3])
    v_app = 0.0 if seed < 2 else 0.002 + rng.random()
    if seed == 7:  # q2 = 0: the arm stretched out, J singular
        x["terms"] = PlanarTwoLink().terms(np.array([0.4, 0.0]), x["qd"])
    M, C, g, p, J, Jdot = x["terms"]
    out = tuple(np.empty(2) for _ in range(6))
    work = np.empty(law.law_work_shape(2, 2))
    args = (x["theta"], x["nh"], x["dF"], x["n0"], x["gains"], x["D"], x["Gamma"], x["Gamma_n"])
    blend = (adapt, engage, v_app, law.square_resolution(2))
    dF_dot, jm = law.adaptive_law_into(out, work, x["terms"], x["qd"], x["f"], x["refs"], *args, *blend)
    assert (jm < law.SINGULARITY_TOL) == (seed == 7)
    terms = (M[0, 0], M[0, 1], M[1, 1], C[0, 0], C[0, 1], C[1, 0], *g, *p, *_t(J), *_t(Jdot))
    got = _planar.adaptive_law_planar_blended(
        terms,
        _t(x["qd"]),
        x["f"],
        tuple(np.concatenate([np.ravel(r) for r in x["refs"]])),
        *[v if np.ndim(v) == 0 else _t(v) for v in args],
        adapt,
        engage,
        v_app,
    )
    u, th_dot, n_dot, s, prd, prdd = out
    want = (*u, *th_dot, *n_dot, dF_dot, *s, *prd, *prdd, jm)
    assert all(a == b or (np.isnan(a) and np.isnan(b)) for a, b in zip(got, want, strict=True))


# --- The Cartesian kernels of the vectorised loop -----------------------------------------------
def test_the_generated_cartesian_kernels_are_up_to_date():
    """fast/_cart3.py is what fast/_specialise.py makes of the kernels now; if this fails,
    regenerate it: python -m adaptive_contact.fast._specialise"""
    assert _specialise.CART_TARGET.read_text() == _specialise.source(_specialise.CARTESIAN3)


@pytest.mark.parametrize("seed", range(10))
def test_the_cartesian_kernels_compute_what_the_array_kernels_compute(seed):
    """Bit for bit on the 3-axis Cartesian robot, as the planar kernels (half the cases on S's
    boundary, a long Euler step leaving S)."""
    rng = np.random.default_rng(200 + seed)
    robot = CartesianRobot(masses=tuple(rng.uniform(0.5, 3.0, 3)), offset=tuple(rng.standard_normal(3)))
    q, qd = rng.standard_normal(3), rng.standard_normal(3)
    terms = robot.terms(q, qd)
    M, C, g, p, J, Jdot = terms
    nh = rng.standard_normal(3)
    n0 = nh / np.linalg.norm(nh)
    if seed % 2:  # n_hat orthogonal to n0: on S's boundary for eps > 0
        n0 = np.cross(nh, rng.standard_normal(3))
        n0 /= np.linalg.norm(n0)
    gains = np.abs(rng.standard_normal(law.N_GAINS)) + 0.1
    gains[law.MU] = 1.0 if rng.integers(2) else 1.3
    gains[law.EPSILON] = 0.2
    refs = (5.0 + rng.random(), rng.standard_normal(), rng.standard_normal(), *rng.standard_normal((3, 3)))
    args = (
        rng.standard_normal(2),
        nh,
        rng.standard_normal(),
        n0,
        gains,
        rng.standard_normal((3, 3)),
        np.abs(rng.standard_normal(2)) + 0.1,
        np.abs(rng.standard_normal(3)) + 0.1,
    )
    f = abs(rng.standard_normal()) * 10
    out = (np.empty(3), np.empty(2), np.empty(3), np.empty(3), np.empty(3), np.empty(3))
    work = np.empty(law.law_work_shape(3, 3))
    dF_dot, jm = law.adaptive_law_into(
        out, work, terms, qd, f, refs, *args, 1.0, 1.0, 0.0, law.square_resolution(3)
    )
    np.testing.assert_array_equal(J, np.eye(3))
    assert np.count_nonzero(M - np.diag(np.diag(M))) == np.count_nonzero(C) == np.count_nonzero(Jdot) == 0
    got = _cart3.adaptive_law_cart3(
        (*np.diag(M), g[2], *p),
        _t(qd),
        f,
        tuple(np.concatenate([np.ravel(r) for r in refs])),
        *[v if np.ndim(v) == 0 else _t(v) for v in args],
    )
    u, th_dot, n_dot, s, prd, prdd = out
    assert got == (*u, *th_dot, *n_dot, dF_dot, *s, *prd, *prdd, jm)

    theta, _, dF, _, _, _, _, Gamma_n = args
    th, nh_new = np.empty(2), np.empty(3)
    dt = 1e-3 if seed < 5 else 0.5
    update = (theta, nh, dF, th_dot, n_dot, dF_dot, dt, n0, Gamma_n, gains[law.EPSILON])
    dF_new = law.euler_update_into(*update, th, nh_new)
    got = _cart3.euler_update_cart3(*[v if np.ndim(v) == 0 else _t(v) for v in update])
    assert got == (*th, *nh_new, dF_new)

    ns, tht = rng.standard_normal(3), rng.standard_normal(2)
    scalars = tuple(rng.standard_normal(6))  # delta_x, df, I_pot, kp, beta, gamma
    vectors = (args[5], args[6], Gamma_n, ns, nh, tht, theta)
    want = simulation.lyapunov_terms(s, M, *vectors, dF, *scalars, True)
    got = _cart3.lyapunov_cart3(_t(s), tuple(np.diag(M)), *map(_t, vectors), dF, *scalars)
    assert got == tuple(want)
