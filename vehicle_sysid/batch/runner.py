"""Run a batch on Dask distributed: an embedded LocalCluster, or an existing scheduler.

At most ``4 x workers`` logs are in flight; each result is stored as soon as it arrives
(:class:`~.store.ResultStore`), so the client never holds the whole batch and a killed
batch loses nothing that finished.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from .errors import BatchError
from .inputs import content_key
from .job import FitOptions, process_log
from .store import ResultStore

__all__ = ['BatchReport', 'run_batch', 'ProgressBar']

#: how long to wait for a scheduler given by address (s)
CONNECT_TIMEOUT = 10.0


@dataclass
class BatchReport:
    """What a batch did: keys in input order, and counts."""

    keys: list[str] = field(default_factory=list)
    skipped: int = 0
    duplicates: list[tuple[str, str]] = field(default_factory=list)  # (log, the earlier log with its content)
    statuses: dict[str, int] = field(default_factory=dict)
    elapsed_s: float = 0.0


class ProgressBar:
    """``done / total, rate, ETA`` on one stderr line (silent when ``quiet``)."""

    def __init__(self, total: int, quiet: bool = False) -> None:
        self.total, self.quiet, self.start, self.done = total, quiet, time.monotonic(), 0

    def step(self) -> None:
        self.done += 1
        if self.quiet:
            return
        elapsed = time.monotonic() - self.start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float('inf')
        width = 30
        filled = int(width * self.done / max(self.total, 1))
        print(f'\r[{"#" * filled}{"." * (width - filled)}] {self.done}/{self.total} logs, {rate:.2f} logs/s, ETA {eta:.0f} s ',
              end='' if self.done < self.total else '\n', file=sys.stderr, flush=True)


def _client(workers: int, scheduler: str | None):
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout=CONNECT_TIMEOUT), None
        except (OSError, TimeoutError) as err:
            raise BatchError(f'scheduler {scheduler} does not answer within {CONNECT_TIMEOUT:g} s ({type(err).__name__})') from err
    import dask

    # worker processes of one thread each; BLAS stays single-threaded in them (vehicle_sysid/__init__).
    # Dask's statistical profiler samples the task thread's stack every 10 ms: measured, it made
    # each fit ~10 % slower (a 30-s log: median 136 ms in a worker, 123 ms without, 93 ms in this process).
    # Dask also starts its workers with MALLOC_TRIM_THRESHOLD_=65536, which turns off glibc's
    # dynamic mmap threshold: every array above 128 kB (a fit's RK4 stages) is then mmap'ed and
    # page-faulted afresh; measured, a 30-s fit took 186 ms instead of 131 ms in the same process.
    # The event loop's 20-ms tick and the 0.5-s system monitor (dashboard figures, off here) cost
    # another ~8 % (147 ms against 137 ms at a 1-s tick; the fit in this process: 134 ms)
    with dask.config.set({'distributed.worker.profile.enabled': False,
                          'distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_': None,
                          'distributed.admin.tick.interval': '1s', 'distributed.admin.system-monitor.interval': '10s',
                          'distributed.worker.memory.monitor-interval': '1s'}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=40)
    return Client(cluster), cluster


def run_batch(logs: Sequence[Path], options: FitOptions, store: ResultStore, *, workers: int | None = None,
              scheduler: str | None = None, force: bool = False, quiet: bool = False) -> BatchReport:
    """Fit every log not already in ``store`` (all with ``force``); results stored as they arrive.

    ``workers`` sizes the embedded cluster (default: the cores); with ``scheduler`` (an
    address) the batch runs on that cluster instead.  Unreadable inputs are error rows,
    a log whose content equals an earlier input's is fitted once (``duplicates``).
    """
    start = time.monotonic()
    report = BatchReport()
    todo: list[tuple[str, str]] = []
    first_of: dict[str, str] = {}
    for path in logs:
        try:
            key = content_key(path, options.text())
        except OSError as err:
            key = hashlib.sha256(f'unreadable {path} {options.text()}'.encode()).hexdigest()[:20]
            store.write(key, {'row': {'log': str(path), 'status': 'error', 'error': f'{path}: cannot read ({err.strerror or err})'}})
            report.keys.append(key)
            continue
        if key in first_of:
            report.duplicates.append((str(path), first_of[key]))
            continue
        first_of[key] = str(path)
        report.keys.append(key)
        if store.done(key) and not force:
            report.skipped += 1
        else:
            todo.append((key, str(path)))
    if todo:
        _run(todo, options, store, workers or os.cpu_count() or 1, scheduler, quiet)
    for row in store.rows(report.keys):
        report.statuses[row['status']] = report.statuses.get(row['status'], 0) + 1
    report.elapsed_s = time.monotonic() - start
    return report


def _run(todo: list[tuple[str, str]], options: FitOptions, store: ResultStore, workers: int, scheduler: str | None,
         quiet: bool) -> None:
    from distributed import as_completed

    client, cluster = _client(workers, scheduler)
    bar = ProgressBar(len(todo), quiet)
    try:
        pending = iter(todo)
        paths = dict(todo)
        in_flight: dict = {}
        limit = 4 * max(workers, len(client.scheduler_info().get('workers', {})) or 1)

        def submit_next():
            item = next(pending, None)
            if item is None:
                return None
            key, path = item
            future = client.submit(process_log, path, options, key=f'vehicle-sysid-{key}', pure=False)
            in_flight[future] = key
            return future

        first = [f for f in (submit_next() for _ in range(limit)) if f is not None]
        queue = as_completed(first)
        for future in queue:
            key = in_flight.pop(future)
            try:
                doc = future.result()
            except Exception as err:  # a worker died or the task could not run: a row, not a stopped batch
                doc = {'row': {'log': paths[key], 'status': 'error', 'error': f'worker failed ({type(err).__name__}: {err})'}}
            store.write(key, doc)
            bar.step()
            following = submit_next()
            if following is not None:
                queue.add(following)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
