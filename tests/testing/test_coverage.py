"""A seeded slice of the coverage benchmark: intervals on logs from the independent truth.

The full study (200 fits per case) is ``benchmarks/bench_coverage.py`` (docs/coverage.md);
here 12 seeds of the seed torpedo (six free, 20 Hz) and 6 each of the sparse and
peer-vehicle cases (seeds 100-111, a slice of the benchmark's 0-199; no setting was tuned
on either), judged two-sided: per case the standardised errors must
have a mean square near 1 (intervals three times too wide give 0.11, half as wide 4),
and over all 144 intervals the coverage must be within 88-99 % of the nominal 95 %.
"""

import math

import numpy as np
import pytest

from vehicle_sysid.testing.coverage import CASES, run_fit

SLICE = {'seed-6free-20Hz': range(100, 112), 'seed-6free-sparse-5Hz': range(100, 106), 'nps-auv-ii-6free-10Hz': range(100, 106)}


@pytest.fixture(scope='module')
def outcomes():
    return {case: [run_fit(CASES[case], seed) for seed in seeds] for case, seeds in SLICE.items()}


@pytest.mark.parametrize('case', SLICE)
def test_every_fit_converges_and_errors_have_unit_mean_square(outcomes, case):
    fits = outcomes[case]
    assert all(o.converged and not o.error for o in fits), [(o.seed, o.message, o.error) for o in fits]
    z2 = [z * z for o in fits for z in o.z.values() if math.isfinite(z)]
    widths = [w for o in fits for w in o.width_over_crb.values() if math.isfinite(w)]
    assert len(z2) == 6 * len(fits)  # every interval bounded: six free coefficients are determined
    assert 0.5 <= np.mean(z2) <= 1.8, f'mean squared standardised error {np.mean(z2):.2f}'
    assert 0.8 <= np.median(widths) <= 1.3, f'median width / Cramer-Rao {np.median(widths):.2f}'


def test_the_95_percent_intervals_cover_between_88_and_99_percent(outcomes):
    covered = [c for fits in outcomes.values() for o in fits for c in o.covered.values()]
    assert len(covered) == 144
    # binomial standard deviation at 95 % over 144 intervals: 1.8 %
    assert 0.88 <= np.mean(covered) <= 0.99, f'coverage {np.mean(covered):.3f} of {len(covered)}'
