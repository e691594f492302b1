"""Monte Carlo of the identifier's running estimate, live over DDS (issue #10's targets).

Per seed: the simulator (seed torpedo, 30 s simulated, PRBS from the autopilot, noise
0.0005 rad / 0.005 m, no undeclared effect), autopilot, recorder and identifier run as
separate processes on simulated time (``vehicle_sysid.closed_loop``); the identifier fits
5-s windows every 2.5 s with all ten coefficients free and keeps its running estimate
(all windows so far, each with its own starting state).  From the estimates file:

* the running estimate at the end: each coefficient's error against the truth, and
  whether value +- 1.96 std holds it (coverage over all coefficients and seeds);
* the ratio of a lone window's standard error (the median over the run's converged
  windows) to the running estimate's at the end, per coefficient.

Run (ROS environment needed; about 50 s per seed on this machine):

    . scripts/ros_env.sh && python benchmarks/bench_running.py --seeds 20 --out docs/running_montecarlo.json
    . scripts/ros_env.sh && python benchmarks/bench_running.py --seeds 10 --priors benchmarks/added_mass_priors.yaml \
        --out docs/running_montecarlo_priors.json    # added mass 10 % off the truth, std 20 %
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import argparse
import json
import math
import statistics
import tempfile
from pathlib import Path

from vehicle_sysid.closed_loop import ClosedLoopOptions, read_estimates, read_running_estimates, run_closed_loop
from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, SEED_TRUE

CONTROL = ('Z_de', 'M_de', 'M_w', 'M_q')  # the terms the target asks within 10 %
Z95 = 1.959963984540054


def one_seed(seed: int, priors: str, work: Path) -> dict:
    options = ClosedLoopOptions(out=work / f'seed{seed}', duration=30.0, real_time_factor=3.0, window=5.0, step=2.5,
                                excitation='prbs', pitch_noise=5e-4, depth_noise=5e-3, seed=seed, priors_file=priors,
                                domain_id=60 + seed % 40, replay=False)
    run_closed_loop(options)
    estimates_file = options.out / 'live_estimates.jsonl'
    running = read_running_estimates(estimates_file)
    windows = [e for e in read_estimates(estimates_file) if e.get('converged')]
    if not running:
        return {'seed': seed, 'running': 0}
    last = running[-1]
    out = {'seed': seed, 'running': len(running), 'end': last['window_end'], 'converged': last.get('converged'),
           'error': {}, 'covered': {}, 'std': {}, 'window_std_ratio': {}}
    for name in COEFFICIENT_NAMES:
        c = last['coefficients'][name]
        truth = SEED_TRUE[name]
        out['error'][name] = (c['value'] - truth) / abs(truth)
        std = c['std'] if c['std'] is not None else math.inf
        out['std'][name] = std
        out['covered'][name] = abs(c['value'] - truth) <= Z95 * std
        lone = [w['coefficients'][name]['std'] for w in windows if w['coefficients'][name]['std'] is not None]
        out['window_std_ratio'][name] = statistics.median(lone) / std if lone and std > 0 else math.nan
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--seeds', type=int, default=20)
    parser.add_argument('--first', type=int, default=0)
    parser.add_argument('--priors', default='', help='identifier priors_file (YAML NAME: {value, std})')
    parser.add_argument('--out', help='JSON of every seed')
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.first, args.first + args.seeds):
            r = one_seed(seed, args.priors, Path(tmp))
            results.append(r)
            if not r['running']:
                print(f'seed {seed}: no running estimate', flush=True)
                continue
            errs = ' '.join(f'{n} {100 * r["error"][n]:+.1f}%' for n in CONTROL)
            print(f'seed {seed}: end {r["end"]:.1f} s, converged {r["converged"]}, {errs}, covered '
                  f'{sum(r["covered"].values())}/10', flush=True)
    done = [r for r in results if r['running']]
    covered = sum(sum(r['covered'].values()) for r in done)
    within = {n: sum(abs(r['error'][n]) <= 0.10 for r in done) for n in CONTROL}
    print(f'{len(done)} of {len(results)} seeds gave a running estimate')
    print(f'coverage of the 95 % intervals at the end: {covered} of {10 * len(done)} ({100 * covered / max(10 * len(done), 1):.1f} %)')
    print('within 10 % of the truth at the end: ' + ', '.join(f'{n} {k}/{len(done)}' for n, k in within.items()))
    for n in COEFFICIENT_NAMES:
        ratios = [r['window_std_ratio'][n] for r in done if math.isfinite(r['window_std_ratio'][n])]
        print(f'  {n:<8} lone-window std / running std at the end: median {statistics.median(ratios) if ratios else math.nan:.2f}')
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1, default=float))


if __name__ == '__main__':
    main()
