"""Is the diagnosis's likelihood-ratio statistic chi-square when the added effect is absent?

    python benchmarks/bench_lr_calibration.py                        # the default cases, 10 noise draws each
    python benchmarks/bench_lr_calibration.py --cases 186 --draws 40 --extra buoyancy_offset
    python benchmarks/bench_lr_calibration.py --out docs/lr_calibration.json

For each case of :func:`vehicle_sysid.testing.diagnosis_cases.random_case` (its vehicle,
length, excitation, rates, truth step, truth effects and free set) the log is flown again
with ``--draws`` noise seeds.  On each log the truth's model (its effects included) and
the same model with one more effect that the truth lacks (``--extra``, a one-parameter
constant by default) are both fitted from the truth's values on the diagnosis's 5-s
segments, and LR = -2 log L(truth's model) - (-2 log L(with the extra effect)) is taken
as the diagnosis takes it (a variance per output).  Under "no such effect" LR is
chi-square(1): mean 1, above 3.84 on 5 % and above 10.83 on 0.1 % of the draws.

Two weightings of the fits are compared, each draw on both: ``third differences`` (the
noise weights of :func:`~vehicle_sysid.core.noise.noise_weights` alone) and ``raised``
(each raised to the truth-model fit's residual precision where that is more than 1.2
times higher, as :func:`~vehicle_sysid.core.diagnosis.diagnose` does since the twelfth
session).  The seeds of every draw are printed, so a draw can be replayed.
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import argparse
import json
import time

import numpy as np

from vehicle_sysid.core.diagnosis import raised_weights
from vehicle_sysid.core.effects import make_effect
from vehicle_sysid.core.errors import SysidError
from vehicle_sysid.core.estimation import OutputErrorEstimator
from vehicle_sysid.core.evidence import minus_two_log_likelihood
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.noise import noise_weights
from vehicle_sysid.core.record import split_record
from vehicle_sysid.testing.diagnosis_cases import random_case
from vehicle_sysid.testing.logs import Scenario, make_log

#: tuning cases with one constant effect or none, sampled from 5 to 50 Hz (fixed before the first run)
DEFAULT_CASES = (186, 179, 133, 64, 66, 62, 68, 61)


def _fit(case, names: list[str], records, weights):
    truth = dict(case.scenario.effects)
    effects = [make_effect(n, **({'omega': truth[n]['omega_wave']} if n == 'periodic_disturbance' and n in truth else {}))
               for n in names]
    model = PitchPlaneModel(case.scenario.vehicle, effects=effects)
    free = [*case.free, *[p for e in effects for p in e.parameter_names]]
    options = {'free': free, 'weights': weights, 'segments': None, 'intervals': 'none', 'input_check': False,
               'estimate_initial_state': ('chi0', 'theta0', 'q0', 'xi0'), 'max_iterations': 300}
    start = {**case.scenario.coefficients, **{k: v for n in names if n in truth for k, v in truth[n].items()}}
    return OutputErrorEstimator(model, **options).fit(records, model.parameter_vector(start))


def draw(case, extra: str, k: int) -> dict:
    """One noise draw of ``case``: LR of ``extra`` under both weightings."""
    scenario = Scenario(**{**case.scenario.__dict__, 'seed': case.scenario.seed + 1000 * k})
    records = split_record(make_log(scenario).record, 5.0)
    names = [n for n, _ in case.scenario.effects]
    third = noise_weights(records)
    small = _fit(case, names, records, third)
    out = {'case': case.seed, 'noise_seed': scenario.seed}
    for label, weights in (('third_differences', third), ('raised', raised_weights(third, small, records))):
        small_w = small if weights == third else _fit(case, names, records, weights)
        big = _fit(case, [*names, extra], records, weights)
        out[label] = minus_two_log_likelihood(small_w, records) - minus_two_log_likelihood(big, records)
        out[f'{label}_weights'] = list(weights)
    return out


def _rates(values: list[float]) -> dict:
    x = np.asarray(values)
    return {'draws': int(x.size), 'mean': float(x.mean()), 'above_3.84': float((x > 3.84).mean()),
            'above_10.83': float((x > 10.83).mean()), 'min': float(x.min()), 'max': float(x.max())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--cases', type=int, nargs='+', default=list(DEFAULT_CASES), help='random_case seeds')
    parser.add_argument('--draws', type=int, default=10, help='noise draws per case')
    parser.add_argument('--extra', default='buoyancy_offset', help='the effect added that the truth lacks')
    parser.add_argument('--out', help='JSON of every draw and the rates')
    args = parser.parse_args()
    rows, t0 = [], time.perf_counter()
    for seed in args.cases:
        case = random_case(seed)
        if args.extra in case.effect_names:
            print(f'case {seed}: the truth has {args.extra}; skipped')
            continue
        print(case.describe(), flush=True)
        for k in range(args.draws):
            try:
                row = draw(case, args.extra, k)
            except SysidError as err:
                print(f'  draw {k}: {err}')
                continue
            rows.append(row)
            print(f'  noise seed {row["noise_seed"]}: LR {row["third_differences"]:8.2f} (third differences)  '
                  f'{row["raised"]:8.2f} (raised; pitch weight x{row["raised_weights"][0] / row["third_differences_weights"][0]:.2f})',
                  flush=True)
    summary = {label: _rates([r[label] for r in rows]) for label in ('third_differences', 'raised')}
    for label, r in summary.items():
        print(f'{label:<18} {r["draws"]} draws: mean LR {r["mean"]:.2f} (chi-square(1): 1), above 3.84 {100 * r["above_3.84"]:.1f} % '
              f'(5 %), above 10.83 {100 * r["above_10.83"]:.1f} % (0.1 %), min {r["min"]:.2f}')
    print(f'{time.perf_counter() - t0:.0f} s')
    if args.out:
        with open(args.out, 'w') as fh:
            json.dump({'extra': args.extra, 'cases': args.cases, 'summary': summary, 'draws': rows}, fh, indent=1)


if __name__ == '__main__':
    main()
