"""fast._inline_copy: numba's inliner copies a callee's IR with one memo per copy, and what it
inlines computes what the function computes."""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.core import inline_closurecall, ir
from numba.core.compiler import run_frontend

from adaptive_contact.fast import _inline_copy


def _branchy(x, y):
    a = x if x > 0.0 else -x
    b = y if y > a else a
    c = a * b if a > 1.0 else a + b
    d = c - x if c > y else c + y
    return a + b + c + d


def test_the_shared_memo_is_installed_in_numbas_inliner():
    assert _inline_copy.INSTALLED
    assert isinstance(inline_closurecall.copy, _inline_copy._SharedMemoCopy)
    assert inline_closurecall.copy.copy is __import__("copy").copy  # the rest is the copy module's


def test_the_blocks_of_one_copy_share_one_scope_and_each_variable_is_copied_once():
    """The inliner's copy (FunctionIR.copy, then each block deep-copied): one scope for all the
    copied blocks, as the source has, not one per block; a second copy is a copy of its own."""
    source = run_frontend(_branchy)
    assert len(source.blocks) > 4 and len({id(b.scope) for b in source.blocks.values()}) == 1

    def inliner_copy(the_ir):
        out = the_ir.copy()
        out.blocks = {label: inline_closurecall.copy.deepcopy(b) for label, b in the_ir.blocks.items()}
        return out

    first, second = inliner_copy(source), inliner_copy(source)
    scopes = {id(b.scope) for b in first.blocks.values()}
    assert len(scopes) == 1
    assert scopes.isdisjoint({id(b.scope) for b in second.blocks.values()})
    assert scopes.isdisjoint({id(b.scope) for b in source.blocks.values()})
    # one Var object per name across the copy's blocks, none of them the source's
    seen = {}
    for block in first.blocks.values():
        for var in block.find_insts(ir.Assign):
            seen.setdefault(var.target.name, set()).add(id(var.target))
    assert seen and all(len(ids) == 1 for ids in seen.values())
    source_ids = {id(a.target) for b in source.blocks.values() for a in b.find_insts(ir.Assign)}
    assert source_ids.isdisjoint(i for ids in seen.values() for i in ids)


def test_what_is_inlined_computes_what_the_function_computes():
    inner = njit(inline="always")(_branchy)

    @njit
    def outer(xs, ys):
        out = np.empty(xs.shape[0])
        for i in range(xs.shape[0]):
            out[i] = inner(xs[i], ys[i]) + inner(ys[i], xs[i])
        return out

    rng = np.random.default_rng(3)
    xs, ys = rng.normal(scale=2.0, size=200), rng.normal(scale=2.0, size=200)
    expected = [_branchy(x, y) + _branchy(y, x) for x, y in zip(xs, ys, strict=True)]
    np.testing.assert_array_equal(outer(xs, ys), expected)
