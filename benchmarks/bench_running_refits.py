"""Monte Carlo of the running estimate's refits on logs the model does not fully describe.

The identifier's running estimate (``core/online.py``: every non-overlapping 5-s window
so far in one fit, refitted each time a window joins) is published only when its refit
converges.  On a real log the model always lacks something; this benchmark measures how
often the refits still converge, on logs of the independent truth (RK4 at 0.005 s, or
0.0025 s at 25 Hz) where three in four carry one undeclared library effect of random
size:

* duration 25-45 s; rate 10, 20 or 25 Hz; PRBS, 3-2-1-1 or doublet (repeated), amplitude
  0.02-0.06 rad; noise log-uniform 0.0002-0.002 rad and 0.002-0.02 m;
* the effect (none with probability 1/4): one of the library's seven, sized by
  :func:`vehicle_sysid.testing.logs.random_effect` (barely visible to large);
* ten coefficients free from the seed's eta0; with probability 1/2 added-mass priors 10 %
  off the truth with std 20 % (noise weights), else the paper's weights.

Windows of 5 s every 2.5 s are fitted as the identifier node does (``WindowFitter``, no
DDS).  Reported: refits converged of refits tried, logs whose last converged refit holds
every window so far, the wall time, and, on the clean logs, how many of the last running
estimate's 95 % intervals hold the truth.  Each case is its seed:
``--first SEED --count 1 -v`` replays one.  Seeds 0-99 were used to choose the refits'
starts (docs/running_estimate.md); 1000-1199 are held out.

    python benchmarks/bench_running_refits.py --first 1000 --count 200 --jobs 2 --out docs/running_refits_heldout_1000.json
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import argparse
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, SEED_INITIAL, SEED_TRUE
from vehicle_sysid.core.errors import SysidError
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.online import WindowFitter
from vehicle_sysid.testing.logs import Scenario, identifier_windows, make_log, random_effect

EFFECTS = ('actuator_lag', 'actuator_delay', 'pitch_sensor_bias', 'buoyancy_offset', 'quadratic_drag', 'elevator_bias',
           'periodic_disturbance')
ADDED_MASS = ('Z_wdot', 'Z_qdot', 'M_wdot', 'M_qdot')
Z95 = 1.959963984540054


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def random_case(seed: int) -> tuple[Scenario, bool]:
    """The case's scenario and whether it has added-mass priors."""
    rng = np.random.default_rng([seed, 77])
    effects = () if rng.uniform() < 0.25 else (random_effect(rng, str(rng.choice(EFFECTS))),)
    rate = float(rng.choice([10.0, 20.0, 25.0]))
    unit = float(rng.uniform(0.3, 1.0))
    kind = str(rng.choice(['prbs', '3-2-1-1', 'doublet']))
    scenario = Scenario(duration=float(rng.uniform(25, 45)), control_period=1 / rate, sample_period=1 / rate, excitation=kind,
                        amplitude=float(rng.uniform(0.02, 0.06)), unit=unit,
                        excitation_repeat=10.0 * unit if kind != 'prbs' else None,
                        pitch_noise=_log_uniform(rng, 2e-4, 2e-3), depth_noise=_log_uniform(rng, 2e-3, 2e-2),
                        depth_change_at=1.0, effects=effects, truth_step=0.0025 if rate == 25 else 0.005,
                        seed=int(rng.integers(1 << 30)), name=f'case {seed}')
    return scenario, bool(rng.uniform() < 0.5)


def run_case(seed: int) -> dict:
    scenario, with_priors = random_case(seed)
    out: dict = {'seed': seed, 'effect': scenario.effects[0][0] if scenario.effects else None, 'priors': with_priors,
                 'duration': round(scenario.duration, 2)}
    try:
        log = make_log(scenario)
    except SysidError as err:
        return {**out, 'error': str(err)}
    model = PitchPlaneModel()
    priors = {n: (1.1 * SEED_TRUE[n], 0.2 * abs(SEED_TRUE[n])) for n in ADDED_MASS} if with_priors else None
    fitter = WindowFitter(model, dict(SEED_INITIAL), priors=priors)
    tried, failures, last = 0, [], None
    tic = time.perf_counter()
    for window in identifier_windows(log.record):
        fits = fitter.fit(window)
        if fits.running is None and fits.running_message.startswith('window overlaps'):
            continue
        tried += 1
        if fits.running is not None and fits.running.converged:
            last = fits.running
        else:
            failures.append(fits.running_message)
    out.update(tried=tried, converged=tried - len(failures), failures=failures, seconds=round(time.perf_counter() - tic, 2),
               last_holds=0 if last is None else len(last.initial_states))
    if last is not None and not scenario.effects:
        z = [(last.values[model.index(n)] - SEED_TRUE[n]) / last.std[model.index(n)] for n in COEFFICIENT_NAMES]
        finite = [v for v in z if math.isfinite(v)]
        out.update(covered=sum(abs(v) <= Z95 for v in finite), intervals=len(finite))
    return out


def summary(results: list[dict]) -> str:
    tried = sum(r.get('tried', 0) for r in results)
    converged = sum(r.get('converged', 0) for r in results)
    whole = sum(1 for r in results if r.get('tried') and r['last_holds'] == r['tried'])
    covered, intervals = sum(r.get('covered', 0) for r in results), sum(r.get('intervals', 0) for r in results)
    seconds = sum(r.get('seconds', 0.0) for r in results)
    errors = sum(1 for r in results if 'error' in r)
    return (f'{len(results)} logs ({errors} could not be flown): running refits converged {converged} of {tried} '
            f'({100 * converged / max(tried, 1):.1f} %); last converged refit holds every window in {whole} logs; '
            f'clean logs: {covered} of {intervals} intervals hold the truth; fitting took {seconds:.0f} s summed')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--first', type=int, default=1000)
    parser.add_argument('--count', type=int, default=200)
    parser.add_argument('--jobs', type=int, default=1)
    parser.add_argument('--out', help='JSON of every case')
    parser.add_argument('-v', '--verbose', action='store_true', help='one line per case')
    args = parser.parse_args()
    seeds = range(args.first, args.first + args.count)
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            results = list(pool.map(run_case, seeds))
    else:
        results = [run_case(seed) for seed in seeds]
    if args.verbose:
        for r in results:
            print(json.dumps({k: v for k, v in r.items() if k != 'failures'}), *r.get('failures', []), sep='\n  ')
    print(summary(results))
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1, default=float))


if __name__ == '__main__':
    main()
