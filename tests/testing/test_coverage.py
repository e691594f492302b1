"""A seeded slice of the coverage benchmark: intervals on logs from the independent truth.

The full study (200 fits per case) is ``benchmarks/bench_coverage.py`` (docs/coverage.md);
here 12 seeds of the seed torpedo (six free, 20 Hz) and 6 of the sparse and peer-vehicle
cases, judged two-sided: the intervals must cover about 95 % and the standardised
errors must have a mean square near 1 (intervals three times too wide give 0.11).
"""

import math

import numpy as np
import pytest

from vehicle_sysid.testing.coverage import CASES, run_fit


@pytest.mark.parametrize('case, seeds', [('seed-6free-20Hz', range(100, 112)), ('seed-6free-sparse-5Hz', range(100, 106)),
                                         ('nps-auv-ii-6free-10Hz', range(100, 106))])
def test_intervals_cover_the_truth_at_about_their_stated_rate(case, seeds):
    outcomes = [run_fit(CASES[case], seed) for seed in seeds]
    assert all(o.converged and not o.error for o in outcomes), [(o.seed, o.message, o.error) for o in outcomes]
    covered = [c for o in outcomes for c in o.covered.values()]
    z2 = [z * z for o in outcomes for z in o.z.values() if math.isfinite(z)]
    widths = [w for o in outcomes for w in o.width_over_crb.values() if math.isfinite(w)]
    assert 0.83 <= np.mean(covered) <= 1.0, f'coverage {np.mean(covered):.3f} of {len(covered)}'
    assert 0.5 <= np.mean(z2) <= 1.8, f'mean squared standardised error {np.mean(z2):.2f}'
    assert 0.8 <= np.median(widths) <= 1.3, f'median width / Cramer-Rao {np.median(widths):.2f}'
