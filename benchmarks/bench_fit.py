"""Benchmark: the Table 1 fit with vehicle_sysid vs a hand-written SciPy baseline.

Baseline: ``scipy.optimize.least_squares`` (trust-region reflective, its default) with
its finite-difference Jacobian over the same RK4 simulator and the same weighted
residuals, from the same eta0 with the initial state known.

Run:  .venv/bin/python benchmarks/bench_fit.py [--repeats 7]
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import argparse
import statistics
import time

import numpy as np
from scipy.optimize import least_squares

from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, SEED_INITIAL, SEED_TRUE
from vehicle_sysid.core.errors import SimulationDiverged
from vehicle_sysid.core.estimation import OutputErrorEstimator
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.simulation import simulate
from vehicle_sysid.core.table1 import cost_at, table1_record


def baseline_fit(record, model, weights):
    sqrt_w = np.sqrt(weights)
    x0 = model.initial_state(record.initial_state, record.elevator[0])
    mask = np.isfinite(record.measurements)
    n_cells = int(mask.sum())
    n_calls = 0

    def residuals(p):
        nonlocal n_calls
        n_calls += 1
        try:
            tr = simulate(model, p, record.time, record.elevator, x0)
        except SimulationDiverged:
            return np.full(n_cells, 1e3)  # what a hand-written script does with a blow-up
        return ((tr.outputs - record.measurements) * sqrt_w)[mask]

    p0 = model.parameter_vector(SEED_INITIAL)
    sol = least_squares(residuals, p0, x_scale='jac', xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000)
    return sol, n_calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=7)
    args = parser.parse_args()
    record = table1_record()
    model = PitchPlaneModel()
    estimator = OutputErrorEstimator(model, intervals='linearised')
    with_intervals = OutputErrorEstimator(model, intervals='auto')
    cost_true = cost_at(estimator, record, dict(SEED_TRUE))

    product_times, interval_times, baseline_times = [], [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        result = estimator.fit(record, SEED_INITIAL)
        product_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        checked = with_intervals.fit(record, SEED_INITIAL)
        interval_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        sol, n_calls = baseline_fit(record, model, estimator.weights)
        baseline_times.append(time.perf_counter() - t0)
    before = sum(result.stage_iterations[:-1])
    reach = next((before + k for k, c in enumerate(result.cost_history) if c <= cost_true), None)
    baseline_cost = float(2 * sol.cost)  # least_squares reports 0.5 * sum r^2
    med_p, med_b = statistics.median(product_times), statistics.median(baseline_times)
    print(f'Table 1 fit from eta0, {args.repeats} repeats, one process')
    print(f'cost at eta_T (4-decimal data): {cost_true:.4g}')
    print(f'vehicle_sysid (LM, sensitivities): median {med_p * 1e3:.1f} ms, {result.iterations} iterations '
          f'(stages {result.stage_iterations}), {result.n_simulations} simulations, cost {result.cost:.4g}, '
          f'cost <= cost(eta_T) at iteration {reach}, converged {result.converged}')
    methods = ', '.join(f'{m} {sum(iv.method == m for iv in checked.intervals)}' for m in sorted({iv.method for iv in checked.intervals}))
    print(f'the same with checked intervals (intervals=auto): median {statistics.median(interval_times) * 1e3:.1f} ms '
          f'({methods})')
    print(f'baseline (least_squares, FD Jacobian): median {med_b * 1e3:.1f} ms, {sol.nfev} evaluations + FD, '
          f'{n_calls} simulations, cost {baseline_cost:.4g}, status {sol.status} ({sol.message})')
    print(f'speed-up: {med_b / med_p:.1f}x')
    worst = max(abs(sol.x[i] / SEED_TRUE[n] - 1) for i, n in enumerate(COEFFICIENT_NAMES))
    print(f'baseline largest relative coefficient deviation from eta_T: {worst:.3g}')


if __name__ == '__main__':
    main()
