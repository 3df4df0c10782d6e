"""numba's on-disk cache for the compiled loop, invalidated when any inlined kernel changes.

numba stamps a cached function with a hash of the file that defines it, and only that file. The
compiled loop inlines kernels from other modules (``register_jitable``: the controller law, the
defences, the robot terms, the sensor model, V and W), so an edit there would leave a stale
loop in the cache. The locators below add a hash of every such file to the stamp. They apply to
the functions of :mod:`adaptive_contact.fast.loop`, :mod:`.lanes`, :mod:`.lanes_full`,
:mod:`.lanes_cart` and :mod:`.lanes_full_cart` only; every other cached function keeps
numba's own locators. If numba's (private) caching layout changes, the fast path still works,
with numba's default stamp (a warning says so).
"""

from __future__ import annotations

import hashlib
import warnings
from pathlib import Path

from . import _inline_copy  # noqa: F401  (numba's inliner with one memo per IR copy, before @njit)

_PACKAGE = Path(__file__).resolve().parent.parent
# Every module whose register_jitable kernels the compiled loop inlines, and the loop itself.
DEPENDENCIES = (
    "fast/loop.py",
    "fast/_mjcalls.py",
    "fast/lanes.py",
    "fast/_planar.py",
    "fast/_cart3.py",
    "fast/layout.py",
    "controller/law.py",
    "controller/safety.py",
    "robots/kernels.py",
    "plants/sensors.py",
    "simulation.py",
    "vmath.py",
)
# The compiled files and what each one's stamp covers: the per-run loop does not use lanes.py or
# the kernels generated for the lanes, so an edit there leaves the per-run loop's cache valid; the
# planar lanes do not use the Cartesian kernels.
# The lanes do not call MuJoCo (fast/_mjcalls.py).
_LANES = tuple(d for d in DEPENDENCIES if d != "fast/_mjcalls.py")
_PLANAR = tuple(d for d in _LANES if d != "fast/_cart3.py")
_LOOP_FILES = {
    str(_PACKAGE / "fast" / "loop.py"): tuple(
        d for d in DEPENDENCIES if d not in ("fast/lanes.py", "fast/_planar.py", "fast/_cart3.py")
    ),
    str(_PACKAGE / "fast" / "lanes.py"): _PLANAR,
    str(_PACKAGE / "fast" / "lanes_full.py"): (*_PLANAR, "fast/lanes_full.py"),
    str(_PACKAGE / "fast" / "lanes_cart.py"): (*_LANES, "fast/lanes_cart.py"),
    str(_PACKAGE / "fast" / "lanes_full_cart.py"): (
        *_LANES,
        "fast/lanes_cart.py",
        "fast/lanes_full.py",
        "fast/lanes_full_cart.py",
    ),
}


def dependency_stamp(files=DEPENDENCIES) -> str:
    """sha256 over the sources of ``files`` (default :data:`DEPENDENCIES`; their content, not
    their times)."""
    h = hashlib.sha256()
    for rel in files:
        h.update(rel.encode())
        h.update((_PACKAGE / rel).read_bytes())
    return h.hexdigest()


def _install():
    try:
        from numba.core import caching
    except ImportError:  # pragma: no cover - numba without the module
        warnings.warn(
            "numba.core.caching not found: the fast path's cache tracks fast/loop.py only", stacklevel=2
        )
        return
    stamps = {path: dependency_stamp(files) for path, files in _LOOP_FILES.items()}

    def stamped(base):
        class Locator(base):
            def get_source_stamp(self):
                return (super().get_source_stamp(), stamps[self._adaptive_contact_file])

            @classmethod
            def from_function(cls, py_func, py_file):
                path = str(Path(py_file).resolve())
                if path not in _LOOP_FILES:
                    return None
                locator = super().from_function(py_func, py_file)
                if locator is not None:
                    locator._adaptive_contact_file = path
                return locator

        Locator.__name__ = Locator.__qualname__ = f"FastLoop{base.__name__}"
        return Locator

    try:
        bases = [caching.UserProvidedCacheLocator, caching.InTreeCacheLocator, caching.UserWideCacheLocator]
        classes = caching.CacheImpl._locator_classes
    except AttributeError:  # pragma: no cover - numba's caching layout changed
        warnings.warn(
            "numba's cache locators changed: the fast path's cache tracks fast/loop.py only", stacklevel=2
        )
        return
    if any(c.__name__.startswith("FastLoop") for c in classes):
        return
    classes[:0] = [stamped(b) for b in bases]


_install()
