"""Benchmark of the compiled simulation kernel against the NumPy paths and the previous code.

    .venv/bin/python benchmarks/bench_kernel.py --previous 3de8262 --out docs/kernel_benchmark.json

Each implementation runs in its own fresh process: this checkout with the compiled loops
(``VEHICLE_SYSID_KERNEL=numba``, its cache warm), the same with ``numpy`` (no numba), and
with ``--previous REV`` the package as it was at REV (a git worktree in a temporary
directory).  Measured in each:

- one simulation with sensitivities of the Table-1 record (5 s, 101 rows, 100 RK4 steps,
  10 coefficient columns), and without them (median of 2000 calls);
- the Table-1 fit from eta0 with linearised intervals (median of 25), and its values;
- ``diagnose`` of the 30-s, 20-Hz logs of bench_diagnose.py (every library effect and a
  clean log, seed 3, 2 workers) and of 2-minute ones (clean, actuator_lag, quadratic_drag);
- ``vehicle-sysid fit`` end to end from process start on the Table-1 data written as a CSV
  (7 rounds, the implementations taking turns), and for this checkout also in the default
  mode and with empty caches (a first run ever).

The identifier's latency is measured by bench_identifier.py (needs ROS 2): run it with
``VEHICLE_SYSID_KERNEL=numpy`` and without.
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _median_time(function, repeats: int) -> float:
    function()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        function()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def measure(quick: bool) -> dict:
    """Everything timed in this process (the package on sys.path as it is)."""
    try:
        from vehicle_sysid.core import kernel
        backend = kernel.warm()
    except ImportError:  # the previous code
        backend = 'previous'
    from vehicle_sysid.core import estimation, simulation
    from vehicle_sysid.core.coefficients import SEED_INITIAL, SEED_TRUE
    from vehicle_sysid.core.diagnosis import diagnose
    from vehicle_sysid.core.estimation import OutputErrorEstimator
    from vehicle_sysid.core.model import PitchPlaneModel
    from vehicle_sysid.core.simulation import simulate, simulate_with_sensitivities
    from vehicle_sysid.core.table1 import table1_record

    sys.path.insert(0, str(HERE))
    from bench_diagnose import OPTIONS, TRUTH, log

    record = table1_record()
    model = PitchPlaneModel()
    p = model.parameter_vector()
    x0 = model.initial_state(record.initial_state, record.elevator[0])
    out = {'backend': backend}
    calls = 200 if quick else 2000
    # two parameter vectors in turn, as in a fit (no evaluation is re-used between calls)
    ps = [p, p * (1 + 1e-6)]
    turn = [0]

    def next_p():
        turn[0] ^= 1
        return ps[turn[0]]

    out['simulation_with_sensitivities_us'] = 1e6 * _median_time(
        lambda: simulate_with_sensitivities(model, next_p(), record.time, record.elevator, x0), calls)
    out['simulation_us'] = 1e6 * _median_time(lambda: simulate(model, next_p(), record.time, record.elevator, x0), calls)
    estimator = OutputErrorEstimator(model, intervals='linearised')

    def single_fit():
        # as a fit in a fresh process: nothing kept from the last repeat (the RK4 grids, the poles)
        for cache in (getattr(simulation, '_cached_grid', None), getattr(estimation, '_poles_cached', None)):
            if cache is not None:
                cache.cache_clear()
        model.__dict__.pop('_last_at', None)
        return estimator.fit(record, SEED_INITIAL)

    out['table1_fit_ms'] = 1e3 * _median_time(single_fit, 5 if quick else 25)
    fit = estimator.fit(record, SEED_INITIAL)
    out['table1_values'] = fit.values.tolist()
    out['table1_iterations'] = fit.iterations

    def diagnose_times(effects, duration):
        times, verdicts = [], []
        for effect in effects:
            rec = log(effect, 3, duration=duration)
            t0 = time.perf_counter()
            d = diagnose(rec, initial=dict(SEED_TRUE), estimator_options=OPTIONS, workers=2)
            times.append(time.perf_counter() - t0)
            verdicts.append(f'{effect or "clean"}: {d.verdict} {",".join(e.name for e in d.effects) or "-"}')
        return times, verdicts

    effects30 = ['actuator_lag', None] if quick else [*sorted(TRUTH), None]
    times, verdicts = diagnose_times(effects30, 30.0)
    out['diagnose_30s_s'] = {'median': statistics.median(times), 'max': max(times), 'each': times, 'verdicts': verdicts}
    if not quick:
        times, verdicts = diagnose_times([None, 'actuator_lag', 'quadratic_drag'], 120.0)
        out['diagnose_120s_s'] = {'median': statistics.median(times), 'max': max(times), 'each': times, 'verdicts': verdicts}
    return out


def _cli_fit_times(python_path: Path, csv: Path, env: dict, repeats: int) -> list[float]:
    command = [sys.executable, '-c', 'import sys; from vehicle_sysid.cli import main; sys.exit(main())', 'fit', str(csv), '-q']
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        # run beside the CSV: `python -c` puts the working directory first on sys.path, and
        # from the checkout that would import this checkout's package whatever PYTHONPATH says
        subprocess.run(command, env={**env, 'PYTHONPATH': str(python_path)}, check=True, capture_output=True, cwd=csv.parent)
        times.append(time.perf_counter() - t0)
    return times


def _run(python_path: Path, mode: str | None, quick: bool, env: dict) -> dict:
    command = [sys.executable, str(HERE / 'bench_kernel.py'), '--measure'] + (['--quick'] if quick else [])
    child_env = {**env, 'PYTHONPATH': str(python_path)}
    if mode:
        child_env['VEHICLE_SYSID_KERNEL'] = mode
    result = subprocess.run(command, env=child_env, check=True, capture_output=True, text=True, cwd=tempfile.gettempdir())
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--previous', metavar='REV', help='also measure the package at this git revision')
    parser.add_argument('--quick', action='store_true', help='fewer repeats and logs (a smoke run)')
    parser.add_argument('--out', help='write the results as JSON')
    parser.add_argument('--cli-only', action='store_true', help='only the command-line runs, into the existing --out file')
    parser.add_argument('--measure', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.quick)))
        return
    env = {k: v for k, v in os.environ.items() if k != 'VEHICLE_SYSID_KERNEL'}
    results = {'machine': f'{os.cpu_count()} cores', 'date': time.strftime('%Y-%m-%d')}
    if args.cli_only:
        results = json.loads(Path(args.out).read_text())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        from vehicle_sysid.core.table1 import table1_record
        from vehicle_sysid.io.csv_log import write_csv_log

        csv = tmp / 'table1.csv'
        write_csv_log(csv, table1_record())
        trees = {'numba': (ROOT, 'numba'), 'numpy': (ROOT, 'numpy')}
        if args.previous:
            subprocess.run(['git', '-C', str(ROOT), 'worktree', 'add', '--detach', str(tmp / 'previous'), args.previous],
                           check=True, capture_output=True)
            trees['previous'] = (tmp / 'previous', None)
        try:
            for name, (tree, mode) in trees.items():
                if not args.cli_only:
                    print(f'measuring {name} ...', flush=True)
                    results[name] = _run(tree, mode, args.quick, env)
            # the command line from process start, the implementations taking turns round by
            # round (this machine's speed drifts by tens of percent within minutes); 'auto'
            # is the default mode with the cache warm, 'first run' with empty caches
            runs = {name: (tree, {**env, **({'VEHICLE_SYSID_KERNEL': mode} if mode else {})})
                    for name, (tree, mode) in trees.items()}
            runs['auto'] = (ROOT, env)
            runs['first run'] = (ROOT, {**env, 'XDG_CACHE_HOME': str(tmp / 'cache'), 'NUMBA_CACHE_DIR': str(tmp / 'numba')})
            cli = {name: [] for name in runs}
            for _ in range(3 if args.quick else 7):
                for name, (tree, run_env) in runs.items():
                    if name == 'first run':  # a fresh cache each time, and its background compile finished
                        shutil.rmtree(tmp / 'cache', ignore_errors=True)
                        shutil.rmtree(tmp / 'numba', ignore_errors=True)
                    cli[name] += _cli_fit_times(tree, csv, run_env, 1)
                    if name == 'first run':
                        time.sleep(20)
            results['cli_fit_s'] = cli
        finally:
            if args.previous:
                subprocess.run(['git', '-C', str(ROOT), 'worktree', 'remove', '--force', str(tmp / 'previous')], capture_output=True)
    _report(results)
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1) + '\n')


def _report(results: dict) -> None:
    names = [n for n in ('numba', 'numpy', 'previous') if n in results]
    print(f'{"":<42}' + ''.join(f'{n:>14}' for n in names))
    rows = [('simulation + sensitivities, 5 s (us)', lambda r: r['simulation_with_sensitivities_us']),
            ('simulation alone, 5 s (us)', lambda r: r['simulation_us']),
            ('Table-1 fit (ms)', lambda r: r['table1_fit_ms']),
            ('diagnose 30 s, 2 workers, median (s)', lambda r: r['diagnose_30s_s']['median']),
            ('diagnose 30 s, max (s)', lambda r: r['diagnose_30s_s']['max']),
            ('diagnose 120 s, median (s)', lambda r: r.get('diagnose_120s_s', {}).get('median', float('nan'))),
            ]
    for label, get in rows:
        print(f'{label:<42}' + ''.join(f'{get(results[n]):>14.4g}' for n in names))
    print('vehicle-sysid fit of the Table-1 data from process start, median (min-max) s: ' + '; '.join(
        f'{name} {statistics.median(t):.3g} ({min(t):.3g}-{max(t):.3g})' for name, t in results['cli_fit_s'].items()))
    if 'numpy' in results:
        a, b = results['numba']['table1_values'], results['numpy']['table1_values']
        print(f'Table-1 values, compiled vs NumPy: largest relative difference {max(abs(x / y - 1) for x, y in zip(a, b)):.2g}')
    for n in names:
        print(f'{n}: ' + '; '.join(results[n]['diagnose_30s_s']['verdicts']))


if __name__ == '__main__':
    main()
