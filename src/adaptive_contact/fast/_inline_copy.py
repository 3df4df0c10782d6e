"""A compile-time fix for numba's IR inliner (``inline="always"``): one memo per copy of a callee.

Before inlining a callee, numba's ``InlineWorker.inline_ir`` copies the callee's IR twice, each
time with ``copy.deepcopy`` block by block, every block with a memo of its own. A variable's
deep copy carries its scope, and the scope holds every variable of the function, so each
block's copy copies the whole scope again: B blocks times V variables per copy, where one copy
of the scope would do. The lane loops inline functions of hundreds of blocks and thousands of
variables (the planar control sample: 338 blocks, 4 583 variables), and this copying was about
a third of their compile time.

Installed here: the deep copies of the blocks of one IR copy (``FunctionIR.copy`` followed by
the inliner's block copies) share one memo, so the scope and each variable are copied once per
IR copy, as the IR itself holds them once. The copied IR is the same IR, shared objects shared
as in the original; the compiled machine code is unchanged (the tests pin the compiled loops
to the readable path bit for bit). Only the inliner's copies change: nothing else in numba
calls the module reference replaced here. If numba's layout differs (no ``copy`` module
reference in ``numba.core.inline_closurecall``, no ``FunctionIR.copy``), nothing is installed
and compiling takes numba's own time.
"""

from __future__ import annotations

import copy
import threading

_state = threading.local()


class _SharedMemoCopy:
    """Stands in for the ``copy`` module inside numba's inliner: ``deepcopy`` of a block of the IR
    that ``FunctionIR.copy`` last copied (on this thread) uses that copy's memo; everything else
    is the ``copy`` module's."""

    def __getattr__(self, name):
        return getattr(copy, name)

    @staticmethod
    def deepcopy(x, memo=None):
        if memo is None and id(x) in getattr(_state, "blocks", ()):
            return copy.deepcopy(x, _state.memo)
        return copy.deepcopy(x, memo)


def _install() -> bool:
    """Install the shared memo (once); whether it is installed."""
    try:
        from numba.core import inline_closurecall, ir
    except ImportError:  # pragma: no cover - numba without the modules
        return False
    if isinstance(getattr(inline_closurecall, "copy", None), _SharedMemoCopy):
        return True
    if getattr(inline_closurecall, "copy", None) is not copy or not hasattr(ir.FunctionIR, "copy"):
        return False  # pragma: no cover - numba's inliner changed: its own copies
    ir_copy = ir.FunctionIR.copy

    def copy_starting_a_memo(self):
        _state.source = self  # kept alive, so that the ids below stay its blocks'
        _state.blocks = {id(b) for b in self.blocks.values()}
        _state.memo = {}
        return ir_copy(self)

    ir.FunctionIR.copy = copy_starting_a_memo
    inline_closurecall.copy = _SharedMemoCopy()
    return True


INSTALLED = _install()
