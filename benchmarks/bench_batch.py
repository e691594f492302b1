"""Benchmark: vehicle-sysid batch on Dask against a plain loop in one process.

Makes N closed-loop logs of the independent truth (30 s, PRBS, seed torpedo; seeds
9000..), then fits them three ways with the batch's own options (six free, the added
mass known): a plain loop over ``process_log`` in this process, the batch with an
embedded LocalCluster of 1 worker, and of 2 workers.  Reports the wall time of each,
the Dask overhead per log (1 worker against the loop) and the 2-worker speed-up, and
checks that the three give the same coefficients.

Run:  .venv/bin/python benchmarks/bench_batch.py --logs 200 [--out docs/batch_benchmark.json]
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import argparse
import json
import tempfile
import time
from pathlib import Path

from vehicle_sysid.batch.inputs import find_logs
from vehicle_sysid.batch.job import FitOptions, process_log
from vehicle_sysid.batch.runner import run_batch
from vehicle_sysid.batch.store import ResultStore
from vehicle_sysid.testing import Scenario, make_log

SIX = ('Z_w', 'Z_q', 'M_w', 'M_q', 'Z_de', 'M_de')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--logs', type=int, default=200)
    parser.add_argument('--duration', type=float, default=30.0)
    parser.add_argument('--out', type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / 'logs'
        folder.mkdir()
        for k in range(args.logs):
            make_log(Scenario(duration=args.duration, excitation='prbs', seed=9000 + k, depth_change_at=1.0)).to_csv(folder / f'log{k:04d}.csv')
        logs = find_logs([str(folder)])
        options = FitOptions(init='true', free=SIX, intervals='linearised')
        start = time.perf_counter()
        loop = {str(p): process_log(str(p), options)['row'] for p in logs}
        t_loop = time.perf_counter() - start
        times, tables = {}, {}
        for workers in (1, 2):
            store = ResultStore(Path(tmp) / f'out{workers}')
            start = time.perf_counter()
            report = run_batch(logs, options, store, workers=workers, quiet=True)
            times[workers] = time.perf_counter() - start
            tables[workers] = {r['log']: r for r in store.rows(report.keys)}
        worst = max(abs(tables[w][log][n] - loop[log][n]) / abs(loop[log][n]) for w in (1, 2) for log in loop for n in SIX
                    if loop[log][n] is not None)
        fit_s = sorted(r['elapsed_s'] for r in loop.values())
        result = {
            'logs': args.logs, 'duration_s': args.duration, 'loop_s': round(t_loop, 2), 'dask_1_worker_s': round(times[1], 2),
            'dask_2_workers_s': round(times[2], 2), 'overhead_per_log_ms': round(1e3 * (times[1] - t_loop) / args.logs, 1),
            'speedup_2_over_1': round(times[1] / times[2], 2), 'median_fit_s': fit_s[len(fit_s) // 2],
            'largest_relative_difference_to_the_loop': worst,
            'statuses': {s: sum(r['status'] == s for r in loop.values()) for s in ('ok', 'not_converged', 'error')},
        }
    print(json.dumps(result, indent=1))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + '\n')


if __name__ == '__main__':
    main()
