"""Refit one effect of a randomised diagnosis case from several starts, as the judge fits it.

    python benchmarks/probe_effect_starts.py 14046 quadratic_drag

Diagnoses the case (``vehicle_sysid.testing.diagnosis_cases.random_case(SEED)``) with the
command line's defaults, then fits the base model with EFFECT added on the diagnosis's
segments (their starting states from the base fit, the diagnosis's weights), from: the
base fit or the user's start (the case's ``initial``) for the coefficients, times zero,
the truth's, or the diagnosis's own round-one values for the effect's parameters. Prints
each fit's likelihood ratio against the base fit: which starts reach the effect's best
valley, and which stop short of it.
"""
from __future__ import annotations

import argparse

from vehicle_sysid.core.diagnosis import diagnose
from vehicle_sysid.core.effects import EFFECT_LIBRARY, make_effect
from vehicle_sysid.core.errors import SysidError
from vehicle_sysid.core.estimation import OutputErrorEstimator
from vehicle_sysid.core.evidence import minus_two_log_likelihood
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.testing.diagnosis_cases import make_log, random_case


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('seed', type=int)
    parser.add_argument('effect', choices=sorted(EFFECT_LIBRARY))
    args = parser.parse_args()
    case = random_case(args.seed)
    base_model = PitchPlaneModel(case.scenario.vehicle)
    d = diagnose(make_log(case.scenario).record, base_model, dict(case.initial), estimator_options={'free': list(case.free)})
    print(case.describe())
    print(f'diagnosis: {d.verdict}, {[e.name for e in d.effects]}')
    base = minus_two_log_likelihood(d.base, d.records)
    truth = dict(case.scenario.effects).get(args.effect, {})
    effect = make_effect(args.effect, **({'omega': truth['omega_wave']} if 'omega_wave' in truth else {}))
    model = PitchPlaneModel(case.scenario.vehicle, effects=[effect])
    options = {'free': [*case.free, *effect.parameter_names], 'weights': d.weights, 'segments': None, 'intervals': 'none',
               'input_check': False, 'horizons': None, 'estimate_initial_state': ('chi0', 'theta0', 'q0', 'xi0')}
    records = [r.with_initial_state(x0) for r, x0 in zip(d.records, d.base.initial_states)]
    screened = next((c for c in d.candidates if c.round == 1 and c.name == args.effect and c.fit is not None), None)
    effect_starts = {'zero': {p: 0.0 for p in effect.parameter_names}}
    if truth:
        effect_starts['truth'] = truth
    if screened is not None:
        effect_starts['round one'] = {p: screened.fit.value(p) for p in effect.parameter_names}
        print(f'round one: LR {screened.statistic:.4g}')
    coefficient_starts = {'base fit': dict(zip(d.base.parameter_names, d.base.values)), "user's start": dict(case.initial)}
    for coefficients_from, coefficients in coefficient_starts.items():
        for effect_from, values in effect_starts.items():
            start = {n: v for n, v in {**coefficients, **values}.items() if n in model.parameter_names}
            label = f'{coefficients_from} + {effect_from}'
            try:
                fit = OutputErrorEstimator(model, **options).fit(records, model.parameter_vector(start))
            except SysidError as err:
                print(f'{label:<28} {err}')
                continue
            shown = ' '.join(f'{p}={fit.value(p):+.3g}' for p in effect.parameter_names)
            print(f'{label:<28} LR {base - minus_two_log_likelihood(fit, d.records):9.4g} {fit.iterations:4d} it  {shown}  '
                  f'{fit.message}')


if __name__ == '__main__':
    main()
