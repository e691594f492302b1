"""What the running estimate's data can tell at best: the Cramer-Rao bound.

The running estimate of the main job fits non-overlapping 5-s windows of a 30-s PRBS
log jointly, each window with its own four initial states.  This computes the Fisher
information of exactly that problem at the truth (noise 0.0005 rad / 0.005 m, weights
1 / noise variance), on logs of the independent truth (seeds 2000..), with all ten
coefficients free and flat, and with Gaussian added-mass priors of 20 % standard
deviation; and, for comparison, of the whole 30 s as one trajectory from one initial
state (what joining the windows could at most recover); and prints each coefficient's
smallest achievable standard error relative to its value.  An estimator "within 10 % of
the truth" most of the time needs a relative standard error near 5 % or below.

Run:  .venv/bin/python benchmarks/crb_running.py [--logs 5] [--out docs/crb_running.json]
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, INERTIA_NAMES, SEED_TRUE
from vehicle_sysid.core.estimation import INITIAL_STATE_NAMES, OutputErrorEstimator
from vehicle_sysid.core.record import split_record
from vehicle_sysid.testing import Scenario, make_log

NOISE = (5e-4, 5e-3)


def jacobians(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Weighted residual Jacobians at the truth: (six 5-s windows, each with its own four
    initial states; the whole 30 s as one trajectory from one initial state)."""
    log = make_log(Scenario(duration=30.0, excitation='prbs', amplitude=0.05, unit=0.5, pitch_noise=NOISE[0], depth_noise=NOISE[1],
                            seed=seed, depth_change_at=1.0))
    rows = {float(t): k for k, t in enumerate(log.record.time)}
    windows = []
    for w in split_record(log.record, 5.0):
        idx = [rows[float(t)] for t in w.time]
        # noise-free outputs and the true starting state: the information at the truth itself
        windows.append(dataclasses.replace(w, pitch=log.true_outputs[idx, 0], depth=log.true_outputs[idx, 1],
                                           initial_state=log.states[idx[0]], segment_index=1))
    whole = dataclasses.replace(log.record, pitch=log.true_outputs[:, 0], depth=log.true_outputs[:, 1], initial_state=log.states[0])
    estimator = OutputErrorEstimator(free=list(COEFFICIENT_NAMES), weights=(1 / NOISE[0] ** 2, 1 / NOISE[1] ** 2), intervals='none',
                                     segments=None, horizons=None, max_iterations=1, estimate_initial_state=list(INITIAL_STATE_NAMES),
                                     input_check=False)
    return estimator.fit(windows, dict(SEED_TRUE)).residual_jacobian, estimator.fit(whole, dict(SEED_TRUE)).residual_jacobian


def relative_bounds(jac: np.ndarray, prior_std: float | None) -> dict[str, float]:
    """Cramer-Rao standard deviation / |value| per coefficient.

    From the SVD of the column-scaled Jacobian, not a pseudo-inverse of J^T J: the whole
    record's J^T J has a condition number near 1e26, beyond double precision, and its
    pseudo-inverse claimed bounds of 0.0-7 % that the SVD shows are 100-4000 %.
    """
    if prior_std is not None:
        rows = np.zeros((len(INERTIA_NAMES), jac.shape[1]))
        for r, name in enumerate(INERTIA_NAMES):
            rows[r, COEFFICIENT_NAMES.index(name)] = 1 / (prior_std * abs(SEED_TRUE[name]))
        jac = np.vstack([jac, rows])
    norms = np.linalg.norm(jac, axis=0)
    _, sv, vt = np.linalg.svd(jac / norms, full_matrices=False)
    std = np.sqrt(((vt.T / sv) ** 2).sum(axis=1)) / norms
    return {n: float(std[k] / abs(SEED_TRUE[n])) for k, n in enumerate(COEFFICIENT_NAMES)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--logs', type=int, default=5)
    parser.add_argument('--out', type=Path)
    args = parser.parse_args()
    jacs = [jacobians(2000 + k) for k in range(args.logs)]
    result = {}
    for label, which, prior in (('ten free, no priors', 0, None), ('added-mass priors, std 20 %', 0, 0.2),
                                ('ten free, no priors, the 30 s as one trajectory', 1, None)):
        bounds = [relative_bounds(pair[which], prior) for pair in jacs]
        result[label] = {n: float(np.median([b[n] for b in bounds])) for n in COEFFICIENT_NAMES}
        print(f'{label}: smallest achievable standard error / |value| (median of {args.logs} logs)')
        print('  ' + '  '.join(f'{n} {100 * v:.1f} %' for n, v in result[label].items()))
    if args.out:
        args.out.write_text(json.dumps({'logs': args.logs, 'noise': NOISE, 'relative_crb': result}, indent=1) + '\n')


if __name__ == '__main__':
    main()
