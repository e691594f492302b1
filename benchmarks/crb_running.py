"""What the running estimate's data can tell at best: the Cramer-Rao bound.

The running estimate of the main job fits non-overlapping 5-s windows of a 30-s PRBS
log jointly, each window with its own four initial states.  This computes the Fisher
information of exactly that problem at the truth (noise 0.0005 rad / 0.005 m, weights
1 / noise variance), on logs of the independent truth (seeds 2000..), with all ten
coefficients free and flat, and with Gaussian added-mass priors of 20 % standard
deviation; and prints each coefficient's smallest achievable standard error relative
to its value.  An estimator "within 10 % of the truth" most of the time needs a
relative standard error near 5 % or below.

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


def fisher_information(seed: int) -> np.ndarray:
    """J^T J (weighted) of the ten coefficients and every window's initial states, at the truth."""
    log = make_log(Scenario(duration=30.0, excitation='prbs', amplitude=0.05, unit=0.5, pitch_noise=NOISE[0], depth_noise=NOISE[1],
                            seed=seed, depth_change_at=1.0))
    rows = {float(t): k for k, t in enumerate(log.record.time)}
    windows = []
    for w in split_record(log.record, 5.0):
        idx = [rows[float(t)] for t in w.time]
        # noise-free outputs and the true starting state: the information at the truth itself
        windows.append(dataclasses.replace(w, pitch=log.true_outputs[idx, 0], depth=log.true_outputs[idx, 1],
                                           initial_state=log.states[idx[0]], segment_index=1))
    estimator = OutputErrorEstimator(free=list(COEFFICIENT_NAMES), weights=(1 / NOISE[0] ** 2, 1 / NOISE[1] ** 2), intervals='none',
                                     segments=None, horizons=None, max_iterations=1, estimate_initial_state=list(INITIAL_STATE_NAMES))
    jac = estimator.fit(windows, dict(SEED_TRUE)).residual_jacobian
    return jac.T @ jac


def relative_bounds(info: np.ndarray, prior_std: float | None) -> dict[str, float]:
    info = info.copy()
    if prior_std is not None:
        for k, name in enumerate(COEFFICIENT_NAMES):
            if name in INERTIA_NAMES:
                info[k, k] += 1 / (prior_std * SEED_TRUE[name]) ** 2
    std = np.sqrt(np.diag(np.linalg.pinv(info)))[: len(COEFFICIENT_NAMES)]
    return {n: float(std[k] / abs(SEED_TRUE[n])) for k, n in enumerate(COEFFICIENT_NAMES)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--logs', type=int, default=5)
    parser.add_argument('--out', type=Path)
    args = parser.parse_args()
    infos = [fisher_information(2000 + k) for k in range(args.logs)]
    result = {}
    for label, prior in (('ten free, no priors', None), ('added-mass priors, std 20 %', 0.2)):
        bounds = [relative_bounds(info, prior) for info in infos]
        result[label] = {n: float(np.median([b[n] for b in bounds])) for n in COEFFICIENT_NAMES}
        print(f'{label}: smallest achievable standard error / |value| (median of {args.logs} logs)')
        print('  ' + '  '.join(f'{n} {100 * v:.1f} %' for n, v in result[label].items()))
    if args.out:
        args.out.write_text(json.dumps({'logs': args.logs, 'noise': NOISE, 'relative_crb': result}, indent=1) + '\n')


if __name__ == '__main__':
    main()
