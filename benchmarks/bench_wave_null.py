"""Monte Carlo of the periodic disturbance's p-value on logs that have no wave.

The diagnosis searches a periodic disturbance's frequency, so its likelihood-ratio
statistic is the largest of many tries (``core/evidence.py: scanned_p_value``).  How
many tries that search is worth decides its false alarms.  This benchmark diagnoses
clean logs of the independent truth (``vehicle_sysid.testing.diagnosis_cases.random_case``
with no effect: both vehicles, 6-120 s, every excitation, rate and noise of the
randomised diagnosis benchmark, ten or six free) with the periodic disturbance as the
only candidate, and reports how often its first-round p-value falls below 0.01, 0.05
and 0.1, counted two ways:

* ``formula``: T / (2 dt) independent tries (T the log's length, dt its measurement
  interval), the count the diagnosis used up to the sixteenth session;
* ``measured``: the tries the diagnosis now measures with white-noise draws through its
  first frequency scan (``Diagnosis.frequency_trials``).

On clean logs a calibrated p-value is uniform: 1 %, 5 % and 10 % below those levels.
Each case is its seed (``--first SEED --count 1 -v`` replays one).  Seeds 20000-20099
were used to choose how the draws are turned into a count (the statistic of each draw
as the likelihood ratio computes it, matched at the 90 % quantile); 20100-20299 are held
out.

    python benchmarks/bench_wave_null.py --first 20100 --count 200 --jobs 2 --out docs/wave_null_heldout_20100.json
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from vehicle_sysid.core.diagnosis import diagnose
from vehicle_sysid.core.errors import SysidError
from vehicle_sysid.core.evidence import frequency_trials, scanned_p_value
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.testing.diagnosis_cases import random_case
from vehicle_sysid.testing.logs import make_log

LEVELS = (0.01, 0.05, 0.1)


def wave_p_values(seed: int) -> dict:
    """The first-round periodic disturbance of the clean case ``seed``: its statistic and
    its p-value by the formula's count of tries and by the measured count."""
    case = random_case(seed, clean_probability=1.0)
    try:
        log = make_log(case.scenario)
        d = diagnose(log.record, PitchPlaneModel(case.scenario.vehicle), dict(case.initial),
                     candidates=['periodic_disturbance'], estimator_options={'free': list(case.free)}, max_effects=1)
    except SysidError as err:
        return {'seed': seed, 'error': str(err)}
    waves = [c for c in d.candidates if c.name == 'periodic_disturbance' and c.round == 1 and c.fit is not None]
    if not waves:
        return {'seed': seed, 'error': 'no periodic disturbance was fitted'}
    wave = min(waves, key=lambda c: c.p_value)
    counted = frequency_trials(d.records)
    return {'seed': seed, 'vehicle': case.vehicle_name, 'duration_s': case.scenario.duration,
            'free': len(case.free), 'statistic': wave.statistic, 'omega_wave': wave.fit.value('omega_wave'),
            'trials_formula': counted, 'trials_measured': d.frequency_trials,
            'p_formula': scanned_p_value(wave.statistic, 4, counted), 'p_measured': wave.p_value}


def summarise(rows: list[dict]) -> dict:
    """How many p-values of each count fall below each of :data:`LEVELS`."""
    done = [r for r in rows if 'statistic' in r]
    out = {'logs': len(done), 'errors': len(rows) - len(done)}
    for key in ('p_formula', 'p_measured'):
        out[key] = {f'below_{level:g}': sum(r[key] < level for r in done) for level in LEVELS}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--first', type=int, default=20100, help='first seed')
    parser.add_argument('--count', type=int, default=100, help='number of clean logs')
    parser.add_argument('--jobs', type=int, default=1, help='logs diagnosed at once')
    parser.add_argument('--out', help='JSON of every log and the counts')
    parser.add_argument('-v', '--verbose', action='store_true', help='print every log')
    args = parser.parse_args()
    seeds = list(range(args.first, args.first + args.count))
    t0 = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            rows = list(pool.map(wave_p_values, seeds))
    else:
        rows = [wave_p_values(s) for s in seeds]
    wall = time.perf_counter() - t0
    if args.verbose:
        for r in rows:
            print(json.dumps(r))
    summary = summarise(rows)
    print(f'{summary["logs"]} clean logs ({summary["errors"]} could not be diagnosed), {wall:.0f} s')
    for key in ('p_formula', 'p_measured'):
        counts = ', '.join(f'{n} below {level}' for level, n in zip(LEVELS, summary[key].values()))
        print(f'{key[2:]:9s}: {counts}   (calibrated: ' + ', '.join(f'{level * summary["logs"]:.0f}' for level in LEVELS) + ')')
    if args.out:
        Path(args.out).write_text(json.dumps({'seeds': [seeds[0], seeds[-1]], 'summary': summary, 'wall_s': wall,
                                              'cases': rows}, indent=1) + '\n')


if __name__ == '__main__':
    main()
