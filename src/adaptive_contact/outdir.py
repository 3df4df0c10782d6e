"""Output folders: made and checked before any work, and locked while one process writes them."""

from __future__ import annotations

import os
from pathlib import Path


class OutputError(OSError):
    """An output folder that cannot be used as asked. The message says what to do."""


def prepare(out: str | Path, option: str = "--out") -> Path:
    """``out`` as an existing, writable folder (made if missing), or an OutputError saying why
    not, before anything is computed."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{option} {str(out)!r} is a file, not a folder; give a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(
            f"{option} {str(out)!r} cannot be made: {exc.strerror or exc}; give another folder"
        ) from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {str(out)!r} is not writable; give a folder you can write to")
    return out


class DirLock:
    """An exclusive lock on DIR/.lock while one process writes DIR (released by the OS if the
    process dies, so a kill -9 never leaves a stale lock). ``busy`` is the error raised when
    another process holds it."""

    def __init__(self, out: Path, busy: Exception):
        self.path = Path(out) / ".lock"
        self.busy = busy

    def __enter__(self):
        self.fh = open(self.path, "w")  # noqa: SIM115
        try:
            import fcntl

            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # no flock on this OS: no protection against two writers
            pass
        except BlockingIOError:
            self.fh.close()
            raise self.busy from None
        return self

    def __exit__(self, *exc):
        self.fh.close()
