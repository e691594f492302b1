"""Coverage of the 95 % intervals, Monte Carlo on logs from the independent truth.

    .venv/bin/python benchmarks/bench_coverage.py --fits 200 --workers 2 --out docs/coverage.md
    .venv/bin/python benchmarks/bench_coverage.py --fits 200 --check docs/coverage.json   # exit 1 if a number moved

Each case (``vehicle_sysid.testing.coverage.CASES``) is flown ``--fits`` times on the
truth (RK4 at 0.005 s, ten times finer than the product's), seeds 0..N-1, and fitted
with ``vehicle-sysid fit``'s defaults from a start perturbed by up to +-20 %.  Reported
per case: nominal vs actual coverage, mean squared standardised error (1 when the
standard errors are right), median interval width over the Cramer-Rao bound, which
interval methods were used, convergence and fit time.  Every failing case keeps its
seed (``run_fit(CASES[name], seed)`` replays it).
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (keeps BLAS single-threaded)

# isort: split

import argparse
import json
import math
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from vehicle_sysid.testing.coverage import CASES, run_fit


def _job(args: tuple[str, int]):
    return run_fit(CASES[args[0]], args[1])


def summarise(name: str, outcomes: list) -> dict:
    covered = [c for o in outcomes for c in o.covered.values()]
    # an unbounded ("none": not determined) interval always covers and claims nothing
    bounded = [c for o in outcomes for n, c in o.covered.items() if o.methods.get(n) != 'none']
    z2 = [z * z for o in outcomes for z in o.z.values() if math.isfinite(z)]
    ratios = [r for o in outcomes for r in o.width_over_crb.values() if math.isfinite(r)]
    methods: dict[str, int] = {}
    for o in outcomes:
        for m in o.methods.values():
            methods[m] = methods.get(m, 0) + 1
    return {
        'case': name, 'fits': len(outcomes), 'intervals': len(covered),
        'coverage': float(np.mean(covered)) if covered else math.nan,
        'bounded_intervals': len(bounded), 'bounded_coverage': float(np.mean(bounded)) if bounded else math.nan,
        'mean_z2': float(np.mean(z2)) if z2 else math.nan,
        'median_width_over_crb': float(np.median(ratios)) if ratios else math.nan,
        'converged': sum(o.converged for o in outcomes), 'errors': sum(bool(o.error) for o in outcomes),
        'median_fit_s': float(np.median([o.elapsed_s for o in outcomes])),
        'max_fit_s': float(np.max([o.elapsed_s for o in outcomes])),
        'methods': methods,
        'uncovered_seeds': sorted({o.seed for o in outcomes if not all(o.covered.values())}),
        'failed_seeds': sorted({o.seed for o in outcomes if o.error or not o.converged}),
    }


def markdown(rows: list[dict], command: str) -> str:
    lines = ['# Coverage of the 95 % intervals', '',
             'Monte Carlo on logs flown on the independent truth (`vehicle_sysid/testing/`: Eq. 4 written',
             'afresh, RK4 at 0.005 s, its own LQR autopilot), fitted with `vehicle-sysid fit`\'s defaults from a',
             'start perturbed by up to +-20 %. Measured with', '', f'    {command}', '',
             '| case | fits | intervals | coverage | bounded: coverage | mean z^2 | median width / CRB | converged | errors | '
             'fit time median / max | methods |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        methods = ', '.join(f'{k} {v}' for k, v in sorted(r['methods'].items()))
        lines.append(f"| {r['case']} | {r['fits']} | {r['intervals']} | {100 * r['coverage']:.1f} % | "
                     f"{r['bounded_intervals']}: {100 * r['bounded_coverage']:.1f} % | {r['mean_z2']:.2f} | "
                     f"{r['median_width_over_crb']:.2f} | {r['converged']}/{r['fits']} | {r['errors']} | "
                     f"{r['median_fit_s']:.2f} / {r['max_fit_s']:.2f} s | {methods} |")
    lines += ['', 'bounded: the intervals with at least one finite end ("none", not determined, always covers and',
              'claims nothing), and how often they cover.',
              'mean z^2: the mean of ((estimate - truth) / standard error)^2 over all intervals (1 when the',
              'standard errors are right). Width / CRB: the interval width over 2 x 1.96 x the Cramer-Rao',
              'standard deviation of the same parametrisation at the truth with the true noise variances.',
              'Seeds of uncovered and failed fits are in `coverage.json` beside this file.', '']
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--fits', type=int, default=200)
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--cases', default=','.join(CASES))
    ap.add_argument('--out', default=None, help='write a markdown table here (and JSON beside it)')
    ap.add_argument('--check', type=Path, default=None,
                    help='a JSON of an earlier run (docs/coverage.json): exit 1 when a case it holds came out different')
    args = ap.parse_args(argv)
    names = [n for n in args.cases.split(',') if n]
    unknown = [n for n in names if n not in CASES]
    if unknown:
        print(f'ERROR: unknown case(s) {", ".join(unknown)}; choose from {", ".join(CASES)}', file=sys.stderr)
        return 1
    recorded = None
    if args.check is not None:
        try:
            recorded = json.loads(args.check.read_text(encoding='utf-8'))
        except (OSError, ValueError) as err:
            print(f'ERROR: --check {args.check}: {err}', file=sys.stderr)
            return 1
    rows = []
    ctx = multiprocessing.get_context('fork')
    with ProcessPoolExecutor(args.workers, mp_context=ctx) as pool:
        for name in names:
            t0 = time.perf_counter()
            outcomes = list(pool.map(_job, [(name, seed) for seed in range(args.fits)], chunksize=4))
            row = summarise(name, outcomes)
            rows.append(row)
            print(json.dumps(row), f'({time.perf_counter() - t0:.0f} s)', flush=True)
    if args.out:
        command = (f'.venv/bin/python benchmarks/bench_coverage.py --fits {args.fits} --workers {args.workers} '
                   f'--cases {",".join(names)}')
        Path(args.out).write_text(markdown(rows, command), encoding='utf-8')
        Path(args.out).with_suffix('.json').write_text(json.dumps(rows, indent=1) + '\n', encoding='utf-8')
    if recorded is not None:
        compared, changes = compare(recorded, rows)
        for line in changes:
            print(f'CHANGED: {line}', file=sys.stderr)
        if not compared:
            print(f'ERROR: --check {args.check} holds none of these cases run with {args.fits} fits', file=sys.stderr)
            return 1
        print(f'checked against {args.check}: {", ".join(compared)}: ' + ('changed' if changes else 'the same'))
        return 1 if changes else 0
    return 0


#: how far a number may move before --check calls it changed: the fits are seeded, so a
#: rerun on this machine repeats them; the slack covers floating point across machines
CHECK_TOLERANCE = {'coverage': 0.005, 'bounded_coverage': 0.005, 'mean_z2': 0.01, 'median_width_over_crb': 0.01,
                   'converged': 0, 'errors': 0, 'intervals': 0, 'bounded_intervals': 0}


def compare(recorded: list[dict], rows: list[dict]) -> tuple[list[str], list[str]]:
    """(cases compared, what differs) between a recorded run and this one (cases run with as many fits)."""
    earlier = {r['case']: r for r in recorded}
    compared, changes = [], []
    for row in rows:
        old = earlier.get(row['case'])
        if old is None or old['fits'] != row['fits']:
            continue
        compared.append(row['case'])
        for key, slack in CHECK_TOLERANCE.items():
            if not abs(row[key] - old[key]) <= slack:  # NaN counts as changed
                changes.append(f"{row['case']}: {key} {old[key]:.4g} -> {row[key]:.4g}")
    return compared, changes


if __name__ == '__main__':
    sys.exit(main())
