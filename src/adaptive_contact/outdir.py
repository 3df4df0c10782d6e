"""Output folders: made and checked before any work, and locked while one process writes them."""

from __future__ import annotations

import os
from contextlib import contextmanager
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


@contextmanager
def replacing(path: str | Path, sync: bool = False):
    """A temporary path beside ``path`` (same suffix, so writers that go by it still work) that
    replaces ``path`` when the block ends, or is removed if the block fails: a failed write (a
    full disk, a crash) never leaves a half-written file under the final name. ``sync``: fsync
    the file before the rename, for files a resumed run trusts."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")
    try:
        yield tmp
        if sync:
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.filename is None:
            exc.filename = str(path)  # the file it was for, not its temporary name
        raise


def write_text(path: str | Path, text: str) -> Path:
    """``text`` into ``path`` through :func:`replacing`."""
    with replacing(path) as tmp:
        tmp.write_text(text)
    return Path(path)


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
