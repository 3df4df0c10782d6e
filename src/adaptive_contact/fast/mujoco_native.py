"""The MuJoCo loop of :mod:`.mujoco_loop` as compiled code: the compiled closed loop
(:func:`.loop.closed_loop`, entry :func:`.loop.run_one`, stride ``MUJOCO``) calls MuJoCo's C
functions through their addresses, with the GIL released for the whole run.

The loop computes what the Python loop computes, in its order (the forward pass, the force
reading ``mj_contactForce``, the controller step, one ``mj_step`` per physics step of the
period), on the same mjModel and mjData (their addresses: ``MjModel._address``), so the two give
the same series bit for bit (tests/test_mujoco.py). With the Euler integrator it computes the
period's position and velocity stages once for the reading and the first physics step
(``mj_step1``, ``mj_forwardSkip``, ``mj_step2``) rather than twice (``mj_forward``, then
``mj_step``). The controller step is the one :class:`~adaptive_contact.fast.FastController`
calls, written once in the closed loop, which is compiled once for the per-run loop, the step
and this loop: the problem is unpacked once a run, not once a step.

MuJoCo's functions come from the library the ``mujoco`` package ships and has loaded
(``ctypes`` opens the same file, which the dynamic loader does not load twice). Where it is not
found, :func:`vector` returns None and the Python loop runs. A MuJoCo warning prints as it
does on the Python path. A fatal MuJoCo error (``mju_error``, which the bindings turn into a
Python exception) has no Python frame to go to here: MuJoCo prints it and ends the process.
The one such error a step can raise is an arena overflow, so :func:`covers` takes models with
one contact pair and an arena of at least :data:`MIN_ARENA` bytes (the generated arms have
13 MB and use under 2 kB); others run the Python loop, where the overflow is an exception.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np

# How the loop ended.
COMPLETED, SINGULAR, DIVERGED = 0, 1, 2

# The smallest arena (bytes) covers() accepts: a thousand times what the generated arms use.
MIN_ARENA = 1 << 21


def covers(plant) -> bool:
    """Whether the compiled loop runs this MujocoPlant: the fingertip-surface pair its only
    source of contacts (contact 0 is that pair, which mj_contactForce reads) and an arena of at
    least MIN_ARENA bytes."""
    from .mujoco_loop import _contact_zero_only

    return _contact_zero_only(plant) and plant.model.narena >= MIN_ARENA


def _library() -> Path | None:
    """The MuJoCo shared library inside the ``mujoco`` package, None if there is none."""
    import mujoco

    here = Path(mujoco.__file__).parent
    found = (
        sorted(here.glob("libmujoco.so*"))
        + sorted(here.glob("libmujoco*.dylib"))
        + sorted(here.glob("mujoco.dll"))
    )
    return found[0] if found else None


# The MuJoCo functions the compiled loop calls, in the order of loop.MJ_FORWARD ... MJ_STEP2.
_NAMES = ("mj_forward", "mj_step", "mj_contactForce", "mj_step1", "mj_forwardSkip", "mj_step2")


@functools.lru_cache(maxsize=1)
def _mujoco_functions() -> tuple[int, ...] | None:
    """The addresses of :data:`_NAMES` in the library of :func:`_library`, None where it is not
    found or is another version than the bindings'."""
    path = _library()
    if path is None:
        return None
    import mujoco

    try:
        lib = ctypes.CDLL(str(path))
        lib.mj_versionString.restype = ctypes.c_char_p
        if lib.mj_versionString().decode() != mujoco.mj_versionString():
            return None  # another MuJoCo than the bindings': its structs may differ
        return tuple(ctypes.cast(getattr(lib, name), ctypes.c_void_p).value for name in _NAMES)
    except (OSError, AttributeError):
        return None


def vector(plant, qpos, qvel, qfrc, buf, steps: int) -> np.ndarray | None:
    """The compiled loop's description of this MuJoCo plant (``loop.MJ_LEN`` doubles, see
    ``loop.MJ_FORWARD``): MuJoCo's functions, the plant's mjModel and mjData, the addresses of
    the views qpos, qvel and qfrc of mjData's joint buffers (contiguous) and of ``buf`` (6
    doubles, kept alive by the caller), ``steps`` physics steps a period, and whether a period
    splits its forward pass (the Euler integrator). None where MuJoCo's library is not found
    (the caller then runs its Python loop)."""
    import mujoco

    from . import loop

    fns = _mujoco_functions()
    if fns is None:
        return None
    for a in (qpos, qvel, qfrc, buf):
        if not (a.flags.c_contiguous and a.dtype == np.float64):
            raise ValueError("the compiled MuJoCo loop reads and writes contiguous float64 buffers")
    addresses = (
        *fns,
        plant.model._address,
        plant.data._address,
        qpos.ctypes.data,
        qvel.ctypes.data,
        qfrc.ctypes.data,
        buf.ctypes.data,
    )
    if any(a <= 0 or a >= 2**53 for a in addresses):  # a double holds an address below 2**53 exactly
        return None
    split = plant.model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    mj = np.array([*addresses, steps, 1.0 if split else 0.0], dtype=np.float64)
    assert mj.size == loop.MJ_LEN
    return mj
