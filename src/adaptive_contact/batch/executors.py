"""Where batches run: this process, local worker processes, or a dask.distributed cluster."""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import threading
import time
from collections.abc import Sequence
from contextlib import contextmanager

from ..errors import ScenarioError
from .variants import Variant


class _Serial:
    """In this process, one batch at a time, computed lazily as results are asked for."""

    def __init__(self):
        self._todo = []

    def submit(self, fn, *args):
        fut: cf.Future = cf.Future()
        self._todo.append((fut, fn, args))
        return fut

    def as_completed(self, futures):
        for fut, fn, args in self._todo:
            try:
                fut.set_result(fn(*args))
            except Exception as exc:
                fut.set_exception(exc)
            yield fut
        self._todo = []

    def close(self, cancel=False):
        self._todo = []


def _exit_with_parent(parent: int, period: float = 0.5) -> None:
    """Worker initializer: leave when the parent goes (a kill -9 of the sweep would otherwise
    leave its pool workers waiting for work forever)."""

    def watch():
        while os.getppid() == parent:
            time.sleep(period)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


class _Processes:
    """Local worker processes (spawned: no fork of a threaded parent, same on every OS), each
    leaving on its own if the parent dies."""

    def __init__(self, workers: int):
        ctx = multiprocessing.get_context("spawn")
        self._pool = cf.ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_exit_with_parent, initargs=(os.getpid(),)
        )

    def submit(self, fn, *args):
        return self._pool.submit(fn, *args)

    def as_completed(self, futures):
        return cf.as_completed(futures)

    def close(self, cancel=False):
        self._pool.shutdown(wait=not cancel, cancel_futures=cancel)


class _Dask:
    """A dask.distributed scheduler (``tcp://HOST:PORT``) or an existing ``Client``."""

    def __init__(self, scheduler):
        try:
            import distributed
        except ImportError:
            raise ScenarioError(
                "--scheduler needs dask.distributed: pip install 'adaptive-contact[campaign]'"
            ) from None
        self._dist = distributed
        self._own = not isinstance(scheduler, distributed.Client)
        self._client = distributed.Client(scheduler) if self._own else scheduler

    def submit(self, fn, *args):
        return self._client.submit(fn, *args, pure=False)

    def as_completed(self, futures):
        return self._dist.as_completed(list(futures))

    def close(self, cancel=False):
        if self._own:
            self._client.close()


@contextmanager
def executor(workers: int | None = None, scheduler=None):
    """Where batches run: ``scheduler`` (a dask address or Client) if given, else ``workers``
    local processes (default: all cores), or this process when ``workers == 1``."""
    if scheduler is not None:
        ex = _Dask(scheduler)
    else:
        workers = (os.cpu_count() or 1) if workers is None else workers
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        ex = _Serial() if workers == 1 else _Processes(workers)
    cancel = True
    try:
        yield ex
        cancel = False
    finally:
        ex.close(cancel)


def chunked(variants: Sequence[Variant], size: int) -> list[list[Variant]]:
    if size < 1:
        raise ValueError(f"chunk size must be >= 1, got {size}")
    return [list(variants[i : i + size]) for i in range(0, len(variants), size)]
