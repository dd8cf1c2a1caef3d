"""Where a sweep's units run: in this process, in local worker processes, or on a Ray cluster.

Every back-end runs :func:`qpmp.sweeps.work.run_unit` on (part, unit) pairs and yields
``(unit, rows)`` as units finish (in any order; the sweep puts them in spec order). Each keeps a
bounded number of units in flight, so a sweep of a million tasks does not queue a million.

A worker process that dies (a crash in native code) takes the units it held with it: the local
back-end runs those units again one at a time in a fresh pool, and a unit that kills its worker
twice becomes ``CRASHED`` rows; on Ray, the task's own error says which unit it was.
"""

from __future__ import annotations

import collections
import multiprocessing
import os
import socket
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from qpmp.errors import OptionError, QpmpError
from qpmp.sweeps.spec import Part, Unit
from qpmp.sweeps.work import fault_rows, run_unit

Job = tuple[Part, Unit]
Rows = list[dict[str, Any]]


class Backend(Protocol):
    """Runs units; yields each with its rows as it finishes."""

    workers: int

    def run(self, jobs: Iterable[Job]) -> Iterator[tuple[Unit, Rows]]: ...

    def close(self) -> None: ...


class Serial:
    """Every unit in this process, in order (the reference the others must match)."""

    workers = 1

    def run(self, jobs: Iterable[Job]) -> Iterator[tuple[Unit, Rows]]:
        for part, unit in jobs:
            yield unit, run_unit(part, unit)

    def close(self) -> None:
        pass


class Processes:
    """Local worker processes (``spawn``ed, so no state of this process is inherited). ``work`` is the
    function run per unit (a module-level function, importable by the workers)."""

    def __init__(self, workers: int, work: Callable[[Part, Unit], Rows] = run_unit) -> None:
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise OptionError("workers", workers, "must be an integer >= 1")
        self.workers = workers
        self._work = work
        self._context = multiprocessing.get_context("spawn")
        self._pool: ProcessPoolExecutor | None = None

    def _fresh_pool(self) -> ProcessPoolExecutor:
        self.close()
        self._pool = ProcessPoolExecutor(self.workers, mp_context=self._context)
        try:
            self._pool.submit(_ready).result()
        except BrokenProcessPool as exc:
            raise QpmpError(
                "the sweep's worker processes died at start-up; a script that calls qpmp.sweep with "
                "workers > 1 must guard it with `if __name__ == '__main__':` (the workers are spawned "
                "and import the script)"
            ) from exc
        return self._pool

    def run(self, jobs: Iterable[Job]) -> Iterator[tuple[Unit, Rows]]:
        queue = iter(jobs)
        suspects: collections.deque[Job] = collections.deque()  # units held by a worker that died
        crashes: collections.Counter[str] = collections.Counter()
        pool = self._fresh_pool()
        in_flight: dict[Future[Rows], Job] = {}
        exhausted = False
        while True:
            # suspects run alone, so that a second crash is theirs
            limit = 1 if suspects else 2 * self.workers
            while len(in_flight) < limit and not (suspects and in_flight):
                job = suspects.popleft() if suspects else next(queue, None)
                if job is None:
                    exhausted = True
                    break
                in_flight[pool.submit(self._work, *job)] = job
            if not in_flight:
                if exhausted and not suspects:
                    return
                continue
            done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
            try:
                finished = [(in_flight[f][1], f.result()) for f in done]
            except BrokenProcessPool:
                for part, unit in in_flight.values():
                    crashes[unit.key] += 1
                    if crashes[unit.key] >= 2:
                        yield (
                            unit,
                            fault_rows(
                                part, unit, "CRASHED", "the worker process died running this task (twice)"
                            ),
                        )
                    else:
                        suspects.append((part, unit))
                in_flight.clear()
                pool = self._fresh_pool()
                continue
            for f in done:
                del in_flight[f]
            yield from finished

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _ready() -> bool:
    """A worker's first job: it started and imported qpmp."""
    return True


class Ray:
    """Ray tasks on a cluster: ``address="auto"`` is :func:`ray.init`'s own search (``RAY_ADDRESS``,
    then a cluster started on this machine with ``ray start``, else a new local instance);
    ``"local"`` always starts a local instance; anything else is a cluster address
    (``ray://host:10001`` or ``host:6379``). Every node needs qpmp installed."""

    def __init__(self, address: str) -> None:
        try:
            import ray
        except ImportError as exc:
            raise OptionError("ray", address, "needs Ray: pip install 'qpmp[ray]'") from exc
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            target = os.environ.get("RAY_ADDRESS") if address == "auto" else address
            if target and target not in ("auto", "local"):
                _check_reachable(target)
            ray.init(
                address=None if address == "auto" else address,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote = ray.remote(max_retries=0)(run_unit)

    def run(self, jobs: Iterable[Job]) -> Iterator[tuple[Unit, Rows]]:
        ray = self._ray
        queue = iter(jobs)
        in_flight: dict[Any, Job] = {}
        while True:
            while len(in_flight) < 2 * self.workers:
                job = next(queue, None)
                if job is None:
                    break
                in_flight[self._remote.remote(*job)] = job
            if not in_flight:
                return
            [ref], _ = ray.wait(list(in_flight), num_returns=1)
            part, unit = in_flight.pop(ref)
            try:
                rows = ray.get(ref)
            except ray.exceptions.RayError as exc:
                rows = fault_rows(part, unit, "CRASHED", f"the Ray task failed: {type(exc).__name__}: {exc}")
            yield unit, rows

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()


RAY_CONNECT_TIMEOUT = 5.0  # s to open a TCP connection to a cluster's address before ray.init


def _check_reachable(address: str) -> None:
    """An :class:`OptionError` unless a TCP connection opens to ``address`` (``host:port`` or
    ``ray://host:port``) within RAY_CONNECT_TIMEOUT: ``ray.init`` retries an address where nothing
    answers for minutes (measured: still retrying after 3 min)."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise OptionError("ray", address, "expected 'auto', 'local', host:port or ray://host:port")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_TIMEOUT).close()
    except OSError as exc:
        raise OptionError("ray", address, f"no Ray cluster answers there ({exc})") from None


def backend(workers: int | None = None, ray: str | None = None) -> Backend:
    """The back-end for ``workers`` local processes (``None``: every core; 1: this process), or
    for Ray at ``ray`` (see :class:`Ray`)."""
    if ray is not None:
        if not isinstance(ray, str) or not ray:
            raise OptionError("ray", ray, "expected 'auto', 'local' or a cluster address")
        return Ray(ray)
    count = (os.cpu_count() or 1) if workers is None else workers
    if not isinstance(count, int) or isinstance(count, bool) or count < 1:
        raise OptionError("workers", workers, "must be an integer >= 1 (or None: every core)")
    return Serial() if count == 1 else Processes(count)
