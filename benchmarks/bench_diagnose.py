"""Benchmark of residual tracing: `diagnose` on a 30-s log at 20 Hz with the full library.

    python benchmarks/bench_diagnose.py                    # every library effect once, then a clean log
    python benchmarks/bench_diagnose.py --effect actuator_lag --workers 2
    python benchmarks/bench_diagnose.py --workers 2 --duration 120   # the 2-minute logs
    python benchmarks/bench_diagnose.py --false-alarms 40  # clean seeded logs: how often not 'adequate'
    python benchmarks/bench_diagnose.py --power 4          # each effect at 1, 1/2, 1/4, 1/8 of its size, seeds 1-4
    python benchmarks/bench_diagnose.py --random 100 --first 2000 --jobs 2 --out docs/diagnosis_heldout_2000.json
                                                           # randomised logs of vehicle_sysid.testing.diagnosis_cases
    python benchmarks/bench_diagnose.py --seeds 60-199 14000-14099 15000-15099 --jobs 2 --out pool.json
                                                           # several seed ranges at once (inclusive)

The randomised cases (``--random``) are drawn from their seeds by
:func:`vehicle_sysid.testing.diagnosis_cases.random_case` (two vehicles, 6-120 s, five
excitations, 5-50 Hz, a truth integrated 2-20 times finer than the log, zero, one or two
effects from barely visible to large, ten or six free) and scored by ``judge_case``;
seeds 0-199 are the tuning set; 1000-1099 was a held-out set until its cases were read one
by one (now a second tuning set); 2000-2099 is held out (judged, never tuned on).
Replay one: ``--random 1 --first SEED -v``.

The logs are the tests' (tests/core/test_diagnosis.py): a seeded closed loop with a PRBS
on the elevator, noise 5e-4 rad and 5e-3 m, added-mass terms held at their known values.
Prints, per log, the verdict, the first effect, cost before and after, the wall time and
the recovered parameters against the truth.
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import argparse
import json
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict

from vehicle_sysid.core.autopilot import DepthAutopilot, simulate_closed_loop
from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, INERTIA_NAMES, SEED_TRUE
from vehicle_sysid.core.diagnosis import DEFAULT_ALPHA, diagnose
from vehicle_sysid.core.effects import EFFECT_LIBRARY, VISIBLE_EXAMPLES, make_effect
from vehicle_sysid.core.excitation import make_excitation
from vehicle_sysid.core.model import PitchPlaneModel

NOISE = (5e-4, 5e-3)
TRUTH = VISIBLE_EXAMPLES
OPTIONS = {'weights': (1 / NOISE[0] ** 2, 1 / NOISE[1] ** 2), 'free': [n for n in COEFFICIENT_NAMES if n not in INERTIA_NAMES]}


def scaled_truth(effect: str | None, scale: float = 1.0) -> dict[str, float]:
    """The effect's parameters at ``scale`` times their size in the tests (a wave's frequency kept)."""
    return {k: v if k == 'omega_wave' else scale * v for k, v in TRUTH.get(effect, {}).items()}


def log(effect: str | None, seed: int, scale: float = 1.0, duration: float = 30.0):
    base = PitchPlaneModel()
    autopilot = DepthAutopilot(base, base.parameter_vector())
    effects = [] if effect is None else [make_effect(effect, **({'omega': 2.0} if effect == 'periodic_disturbance' else {}))]
    truth = PitchPlaneModel(effects=effects)
    p = truth.parameter_vector(scaled_truth(effect, scale))
    return simulate_closed_loop(truth, p, autopilot, duration, excitation=make_excitation('prbs', 0.03, 0.5, 1.0, seed=seed),
                                noise_std=NOISE, seed=seed, depth_change_at=1.0).record


def run(effect: str | None, seed: int, workers: int = 1, duration: float = 30.0) -> tuple[str, float]:
    record = log(effect, seed, duration=duration)
    t0 = time.perf_counter()
    d = diagnose(record, initial=dict(SEED_TRUE), estimator_options=OPTIONS, workers=workers)
    elapsed = time.perf_counter() - t0
    found = ', '.join(e.name for e in d.effects) or '-'
    print(f'{effect or "(clean)":<22} seed {seed}: {d.verdict:<11} {found:<22} cost {d.before.cost:9.4g} -> {d.after.cost:9.4g}'
          f'   {elapsed:6.1f} s', flush=True)
    for name, true_value in TRUTH.get(effect, {}).items():
        if name in d.final.parameter_names:
            k = d.final.parameter_names.index(name)
            print(f'    {name:<14} {d.final.values[k]:+.5g} +- {d.final.std[k]:.2g}   (true {true_value:+.5g})')
    return d.verdict, elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--effect', choices=sorted(EFFECT_LIBRARY), help='one effect (default: each in turn, then a clean log)')
    parser.add_argument('--seed', type=int, default=3)
    parser.add_argument('--duration', type=float, default=30.0, help='log length (s) of the per-effect logs')
    parser.add_argument('--workers', type=int, default=1, help='processes refitting candidates (vehicle-sysid diagnose uses 2)')
    parser.add_argument('--false-alarms', type=int, default=0, metavar='N', help='also diagnose N clean logs (seeds 100...)')
    parser.add_argument('--power', type=int, default=0, metavar='N',
                        help='only the detection power: each effect at 1, 1/2, 1/4, 1/8 of its size over seeds 1..N')
    parser.add_argument('--random', type=int, default=0, metavar='N', help='diagnose N randomised cases (seeds --first ...)')
    parser.add_argument('--first', type=int, default=0, help='first seed of --random')
    parser.add_argument('--seeds', nargs='+', metavar='A-B', help='randomised cases of these inclusive seed ranges (instead of --random)')
    parser.add_argument('--alpha', type=float, default=DEFAULT_ALPHA, help='the diagnosis\'s level (randomised cases; default %(default)g)')
    parser.add_argument('--jobs', type=int, default=1, help='cases diagnosed at once (--random)')
    parser.add_argument('--out', help='JSON of every --random case and the rates')
    parser.add_argument('--two-effects', action='store_true', help='of the --random seeds, only the cases with two effects')
    parser.add_argument('-v', '--verbose', action='store_true', help='describe every --random case')
    args = parser.parse_args()
    if args.seeds:
        try:
            seeds = [s for r in args.seeds for s in _seed_range(r)]
        except ValueError as err:
            parser.error(str(err))
        randomised(seeds, args.jobs, args.out, args.verbose, args.alpha)
        return
    if args.random:
        seeds = range(args.first, args.first + args.random)
        if args.two_effects:
            from vehicle_sysid.testing.diagnosis_cases import random_case

            seeds = [s for s in seeds if len(random_case(s).effect_names) == 2]
        randomised(seeds, args.jobs, args.out, args.verbose, args.alpha)
        return
    if args.power:
        power(args.power, args.workers, [args.effect] if args.effect else sorted(TRUTH))
        return
    times = []
    for effect in [args.effect] if args.effect else [*sorted(TRUTH), None]:
        times.append(run(effect, args.seed, args.workers, args.duration)[1])
    print(f'wall time per diagnosis: median {statistics.median(times):.1f} s, max {max(times):.1f} s')
    if args.false_alarms:
        verdicts = [run(None, 100 + k)[0] for k in range(args.false_alarms)]
        alarms = sum(v != 'adequate' for v in verdicts)
        print(f'false alarms on clean logs: {alarms} of {len(verdicts)} ({100 * alarms / len(verdicts):.1f} %)')


def power(n_seeds: int, workers: int, effects: list[str]) -> None:
    """How often each effect, made smaller, is still named first and leaves a white residual."""
    print(f'{"effect":<22} {"size":>6}  named first  explained  (seeds 1-{n_seeds})  the others: seed verdict effects')
    for effect in effects:
        for scale in (1.0, 0.5, 0.25, 0.125):
            named = explained = 0
            misses = []
            for seed in range(1, n_seeds + 1):
                d = diagnose(log(effect, seed, scale), initial=dict(SEED_TRUE), estimator_options=OPTIONS, workers=workers)
                named += bool(d.effects) and d.effects[0].name == effect
                explained += d.effect == effect
                if d.effect != effect:
                    misses.append(f'{seed} {d.verdict} {"+".join(e.name for e in d.effects) or "-"}')
            print(f'{effect:<22} {scale:>6.3g}  {named:>5} of {n_seeds}  {explained:>4} of {n_seeds}   {"; ".join(misses)}', flush=True)


def _seed_range(text: str) -> range:
    """'A-B' (inclusive) or 'A' as a range of seeds."""
    first, _, last = text.partition('-')
    if not first.isdigit() or not (last.isdigit() or not last) or int(last or first) < int(first):
        raise ValueError(f'--seeds: {text!r} is not a seed range A-B (A <= B, non-negative integers)')
    return range(int(first), int(last or first) + 1)


def _judge(seed: int, alpha: float = DEFAULT_ALPHA):
    from vehicle_sysid.testing.diagnosis_cases import judge_case, random_case

    return judge_case(random_case(seed), alpha=alpha)


def randomised(seeds: range | list[int], jobs: int, out: str | None, verbose: bool, alpha: float = DEFAULT_ALPHA) -> None:
    """Diagnose randomised cases; print one line each and the issue's rates."""
    from vehicle_sysid.testing.diagnosis_cases import random_case, rates, tally

    outcomes = []
    t0 = time.perf_counter()
    with ProcessPoolExecutor(jobs) as pool:
        for c in pool.map(_judge, seeds, [alpha] * len(seeds)):
            outcomes.append(c)
            shown = ', '.join(f'{n}{"" if c.visible.get(n) else "(invisible)"} LR {c.statistic.get(n, float("nan")):.3g}'
                              + (f' ({c.statistic_given.get(n, float("nan")):.3g} given the other)' if len(c.truth) > 1 else '')
                              for n in c.truth) or 'clean'
            alts = '; '.join(f'{k}~{"/".join(v)}' for k, v in c.alternatives.items() if v)
            print(f'{c.seed:>6} {c.outcome:<17} truth {shown:<52} said {c.verdict:<11} {"+".join(c.named) or "-":<30}'
                  f'{alts:<30} {c.duration_s:6.1f} s log {c.elapsed_s:6.1f} s  {c.message[:60]}', flush=True)
            if verbose:
                print('       ' + random_case(c.seed).describe())
    wall = time.perf_counter() - t0
    counts, r = tally(outcomes), rates(outcomes)
    print('counts: ' + ', '.join(f'{k} {v}' for k, v in counts.items() if v))
    print(f'correct or honest alias {100 * r["correct_of_visible"]:.1f} % of visible-effect logs, wrongly named '
          f'{100 * r["wrong_of_visible"]:.1f} %, false alarms {100 * r["false_alarm_of_clean"]:.1f} % of clean logs '
          f'(not adequate {100 * r["not_adequate_of_clean"]:.1f} %); {len(outcomes)} cases in {wall:.0f} s')
    # two-effect logs judged with each effect's visibility given the other truth effect
    counts_given, r_given = tally(outcomes, given=True), rates(outcomes, given=True)
    changed = [f'{c.seed} {c.outcome}->{c.outcome_given}' for c in outcomes if c.outcome_given and c.outcome_given != c.outcome]
    print(f'visibility given the other effect: correct {100 * r_given["correct_of_visible"]:.1f} %, wrong '
          f'{100 * r_given["wrong_of_visible"]:.1f} % ({", ".join(changed) or "no outcome changed"})')
    if out:
        doc = {'seeds': [seeds.start, seeds.stop] if isinstance(seeds, range) else list(seeds), 'alpha': alpha,
               'counts': counts, 'rates': r, 'wall_s': wall,
               'counts_given_other': counts_given, 'rates_given_other': r_given,
               'cases': [asdict(c) for c in outcomes]}
        with open(out, 'w') as fh:
            json.dump(doc, fh, indent=1, default=float)


if __name__ == '__main__':
    main()
