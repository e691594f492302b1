"""Benchmark: vehicle-sysid batch on Dask against a plain loop in one process.

Makes N closed-loop logs of the independent truth (30 s, PRBS, seed torpedo; seeds
9000..), then fits them with the batch's own options (six free, the added mass known):
a plain loop over ``process_log`` in this process, the batch with an embedded
LocalCluster of 1 worker on the first half and on all N logs, and of 2 workers on all
N.  Reports the wall time of each, the Dask overhead per log (the 1-worker batch's
extra time per extra log over the loop's: the slope from N/2 to N logs, so the
cluster's start and stop are counted once, as the fixed overhead), the 2-worker
speed-up, and checks that all give the same coefficients.

With ``--memory M`` it instead runs M short logs (5 s) on 2 workers and samples this
(the client's) process's resident memory every 0.2 s: bounded memory means the peak
does not grow with the results, which are written to disk as they arrive.

Run:  .venv/bin/python benchmarks/bench_batch.py --logs 200 [--out docs/batch_benchmark.json]
      .venv/bin/python benchmarks/bench_batch.py --memory 2000 [--out docs/batch_memory.json]
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import argparse
import json
import tempfile
import threading
import time
from pathlib import Path

from vehicle_sysid.batch.inputs import find_logs
from vehicle_sysid.batch.job import FitOptions, process_log
from vehicle_sysid.batch.runner import BatchReport, run_batch
from vehicle_sysid.batch.store import ResultStore
from vehicle_sysid.testing import Scenario, make_log

SIX = ('Z_w', 'Z_q', 'M_w', 'M_q', 'Z_de', 'M_de')
OPTIONS = FitOptions(init='true', free=SIX, intervals='linearised')


def _make_logs(folder: Path, count: int, duration: float) -> list[Path]:
    folder.mkdir()
    for k in range(count):
        make_log(Scenario(duration=duration, excitation='prbs', seed=9000 + k, depth_change_at=1.0)).to_csv(folder / f'log{k:04d}.csv')
    return find_logs([str(folder)])


def _batch(logs: list[Path], out: Path, workers: int) -> tuple[float, ResultStore, BatchReport]:
    """Wall time of a batch of ``logs`` into ``out``; its store and report (rows read by the caller)."""
    store = ResultStore(out)
    start = time.perf_counter()
    report = run_batch(logs, OPTIONS, store, workers=workers, quiet=True)
    return time.perf_counter() - start, store, report


def _table(store: ResultStore, report: BatchReport) -> dict[str, dict]:
    return {r['log']: r for r in store.rows(report.keys)}


def speed(count: int, duration: float, tmp: Path) -> dict:
    logs = _make_logs(tmp / 'logs', count, duration)
    half = logs[: count // 2]
    loop, loop_s = {}, {}
    for p in logs:
        start = time.perf_counter()
        loop[str(p)] = process_log(str(p), OPTIONS)['row']
        loop_s[str(p)] = time.perf_counter() - start
    t_loop = sum(loop_s.values())
    t_loop_half = sum(loop_s[str(p)] for p in half)
    t1_half, _, _ = _batch(half, tmp / 'one-half', 1)
    t1, *one = _batch(logs, tmp / 'one', 1)
    t2, *two = _batch(logs, tmp / 'two', 2)
    table1, table2 = _table(*one), _table(*two)
    per_log = ((t1 - t1_half) - (t_loop - t_loop_half)) / (count - len(half))
    worst = max(abs(t[log][n] - loop[log][n]) / abs(loop[log][n]) for t in (table1, table2) for log in loop for n in SIX
                if loop[log][n] is not None)
    fit_s = sorted(r['elapsed_s'] for r in loop.values())
    return {
        'logs': count, 'duration_s': duration, 'loop_s': round(t_loop, 2), 'dask_1_worker_half_s': round(t1_half, 2),
        'dask_1_worker_s': round(t1, 2), 'dask_2_workers_s': round(t2, 2),
        'overhead_per_log_ms': round(1e3 * per_log, 1),
        'fixed_overhead_s': round(t1_half - t_loop_half - per_log * len(half), 2),
        'overhead_total_per_log_ms': round(1e3 * (t1 - t_loop) / count, 1),
        'speedup_2_over_1': round(t1 / t2, 2), 'median_fit_s': fit_s[len(fit_s) // 2],
        'largest_relative_difference_to_the_loop': worst,
        'statuses': {s: sum(r['status'] == s for r in loop.values()) for s in ('ok', 'not_converged', 'error')},
    }


def _rss_kb() -> int:
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    raise RuntimeError('no VmRSS in /proc/self/status')


def memory(count: int, tmp: Path) -> dict:
    logs = _make_logs(tmp / 'logs', count, 5.0)
    samples: list[int] = []
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            samples.append(_rss_kb())
            time.sleep(0.2)

    before = _rss_kb()
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    elapsed, store, report = _batch(logs, tmp / 'out', 2)
    stop.set()
    sampler.join()
    rows = sum(1 for _ in store.rows(report.keys))  # read after sampling: this benchmark's, not the batch's
    stored = sum(f.stat().st_size for f in (tmp / 'out' / 'logs').glob('*.json'))
    quarter = max(len(samples) // 4, 1)
    return {
        'logs': count, 'duration_s': 5.0, 'wall_s': round(elapsed, 1), 'rows': rows,
        'rss_before_mb': round(before / 1024, 1), 'rss_peak_mb': round(max(samples) / 1024, 1),
        # the peak in each quarter of the batch: flat when nothing accumulates per log
        'rss_quarter_peaks_mb': [round(max(samples[k * quarter:(k + 1) * quarter] or [0]) / 1024, 1) for k in range(4)],
        'results_on_disk_mb': round(stored / 2**20, 1), 'samples': len(samples),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--logs', type=int, default=200)
    parser.add_argument('--duration', type=float, default=30.0)
    parser.add_argument('--memory', type=int, default=0, help='instead: this many 5-s logs, the client memory sampled')
    parser.add_argument('--out', type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        result = memory(args.memory, Path(tmp)) if args.memory else speed(args.logs, args.duration, Path(tmp))
    print(json.dumps(result, indent=1))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + '\n')


if __name__ == '__main__':
    main()
