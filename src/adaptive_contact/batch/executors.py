"""Where batches run: this process, local worker processes, or a dask.distributed cluster."""

from __future__ import annotations

import asyncio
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


CONNECT_TIMEOUT = 10.0
"""Seconds to reach a dask scheduler (the environment's ADAPTIVE_CONTACT_SCHEDULER_TIMEOUT overrides it)."""


class SchedulerUnreachable(ScenarioError, ConnectionError):
    """No dask scheduler answered at the address given. Both a ScenarioError and an OSError."""


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ScenarioError(
            "--scheduler needs dask.distributed: pip install 'adaptive-contact[campaign]'"
        ) from None
    return distributed


def check_address(address: str) -> str:
    """``address`` if dask can read it as a scheduler's (``tcp://HOST:PORT``, ``tls://HOST:PORT``;
    a bare ``HOST:PORT`` is tcp), else a one-line ScenarioError that says what to give."""
    comm = _distributed().comm
    parse_address, parse_host_port, registry = comm.parse_address, comm.parse_host_port, comm.registry

    def bad(why):
        return ScenarioError(
            f"--scheduler {address!r} is not a dask scheduler address ({why}); "
            "give tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786"
        )

    if not address.strip():
        raise bad("empty")
    scheme, loc = parse_address(address)
    try:
        registry.get_backend(scheme)
    except ValueError:
        raise bad(f"unknown scheme {scheme}://, dask knows {', '.join(sorted(registry.backends))}") from None
    if scheme == "inproc":  # an address within this process: ip/pid/n
        return address
    try:
        host, port = parse_host_port(loc)
    except ValueError as exc:
        raise bad(str(exc) if "address" in str(exc) else f"the port of {loc!r} is not a number") from None
    if not host:
        raise bad("no host")
    if not 0 < port < 65536:
        raise bad(f"port {port} is not in 1-65535")
    return address


def _timeout(timeout: float | None) -> float:
    if timeout is None:
        raw = os.environ.get("ADAPTIVE_CONTACT_SCHEDULER_TIMEOUT", "")
        try:
            timeout = float(raw) if raw.strip() else CONNECT_TIMEOUT
        except ValueError:
            timeout = -1.0
        if not timeout > 0:
            raise ScenarioError(f"ADAPTIVE_CONTACT_SCHEDULER_TIMEOUT must be seconds > 0, got {raw!r}")
    if not timeout > 0:
        raise ValueError(f"timeout must be > 0 s, got {timeout}")
    return float(timeout)


def _reach(distributed, address: str, timeout: float) -> None:
    """Open and close one connection to ``address``, handshake included, within ``timeout`` s
    (``Client`` waits for a handshake without a limit: a port that accepts and never answers
    would hang it)."""

    async def probe():
        args = distributed.Security().get_connection_args("client")
        comm = await distributed.comm.connect(address, timeout=timeout, **args)
        await comm.close()

    def run():
        asyncio.run(asyncio.wait_for(probe(), timeout))

    with cf.ThreadPoolExecutor(1, thread_name_prefix="scheduler-probe") as pool:
        pool.submit(run).result()  # a thread of its own: the caller may be running an event loop


def connect(scheduler, timeout: float | None = None):
    """A ``distributed.Client`` of ``scheduler``: an address, checked and reached within
    ``timeout`` s (default :data:`CONNECT_TIMEOUT`), or a ``Client``, returned as it is.

    A malformed address is a ScenarioError, one nobody answers at a :class:`SchedulerUnreachable`,
    raised before anything is started."""
    distributed = _distributed()
    if isinstance(scheduler, distributed.Client):
        return scheduler
    timeout = _timeout(timeout)
    if not isinstance(scheduler, str):  # a Cluster object
        return distributed.Client(scheduler, timeout=timeout, set_as_default=False)
    address = check_address(scheduler)
    try:
        if not address.startswith("inproc://"):
            _reach(distributed, address, timeout)
        return distributed.Client(address, timeout=timeout, set_as_default=False)
    except OSError:
        raise SchedulerUnreachable(
            f"no dask scheduler answered at {address} within {timeout:g} s: is `dask scheduler` "
            "running there? start one with `dask scheduler --host 127.0.0.1 --port 8786 "
            "--dashboard-address 127.0.0.1:8787` (docs/campaigns.md), or leave out --scheduler "
            "to run on local processes"
        ) from None
    except (TypeError, ImportError) as exc:  # a tls:// address without certificates, ucx:// without ucx
        why = " ".join(str(exc).split())
        if address.startswith(("tls://", "wss://")):
            why += (
                "; give the client's certificates in the dask config (DASK_DISTRIBUTED__COMM__TLS__CA_FILE, "
                "..._TLS__CLIENT__CERT, ..._TLS__CLIENT__KEY; see docs/campaigns.md)"
            )
        raise SchedulerUnreachable(f"cannot connect to the dask scheduler at {address}: {why}") from None


@contextmanager
def connected(scheduler, timeout: float | None = None):
    """``connect(scheduler)`` for the block (None for None), closed after it unless
    ``scheduler`` was a Client already."""
    if scheduler is None:
        yield None
        return
    client = connect(scheduler, timeout)
    try:
        yield client
    finally:
        if client is not scheduler:
            client.close()


class _Dask:
    """A dask.distributed scheduler (``tcp://HOST:PORT``) or an existing ``Client``."""

    def __init__(self, scheduler):
        self._dist = _distributed()
        self._client = connect(scheduler)
        self._own = self._client is not scheduler

    def submit(self, fn, *args):
        return self._client.submit(fn, *args, pure=False)

    def as_completed(self, futures):
        return self._dist.as_completed(list(futures), loop=self._client.loop)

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
