"""Command line: ``vehicle-sysid fit | reproduce | simulate``.

Only this layer turns the product's errors into one ``ERROR: ...`` line and an exit code.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from . import __version__
from .core.coefficients import COEFFICIENT_NAMES, SEED_INITIAL, SEED_TRUE
from .core.errors import SysidError
from .core.estimation import INITIAL_STATE_NAMES, INTERVAL_METHODS, STEP_RULES, FitResult, OutputErrorEstimator
from .core.model import PitchPlaneModel
from .core.uncertainty import relative_half_width
from .core.vehicle import SEED_TORPEDO, Vehicle
from .io.json_number import json_number
from .io.results import result_to_json

__all__ = ['main']

EXIT_OK, EXIT_ERROR, EXIT_NOT_CONVERGED = 0, 1, 3
#: what the main job's simulated vehicle has and the identifier's model lacks
DEFAULT_TRUTH_EFFECT = 'actuator_lag=tau_servo:0.15'


def _write_json(path: str, doc: dict[str, Any]) -> None:
    try:
        Path(path).write_text(json.dumps(doc, indent=2, allow_nan=False) + '\n', encoding='utf-8')
    except OSError as err:
        msg = f'{path}: cannot write JSON ({err.strerror or err})'
        raise SysidError(msg) from err


def _progress(iteration: int, cost: float, damping: float) -> None:
    print(f'iteration {iteration:4d}  cost {cost:.6e}  damping {damping:.2e}', file=sys.stderr, flush=True)


def _vehicle(path: str | None) -> Vehicle:
    if path is None:
        return SEED_TORPEDO
    from .io.yaml_file import read_vehicle

    return read_vehicle(path)


def _initial(spec: str, model: PitchPlaneModel) -> dict[str, float]:
    if spec == 'seed':
        return dict(SEED_INITIAL)
    if spec == 'true':
        return dict(SEED_TRUE)
    from .io.yaml_file import read_coefficients

    return read_coefficients(spec, model.parameter_names)


def _names(text: str | None, allowed: Sequence[str], what: str) -> list[str]:
    if text is None:
        return []
    names = [n.strip() for n in text.replace(' ', ',').split(',') if n.strip()]
    bad = [n for n in names if n not in allowed]
    if bad:
        msg = f'{what}: unknown name(s) {", ".join(bad)}; choose from {", ".join(allowed)}'
        raise SysidError(msg)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise SysidError(f'{what}: {", ".join(twice)} given twice')
    return names


#: --plot formats (matplotlib's raster and vector writers)
PLOT_FORMATS = ('png', 'pdf', 'svg', 'jpg', 'jpeg', 'tif', 'tiff', 'webp', 'eps', 'ps')


def _short(name: object, limit: int = 120) -> str:
    text = str(name)
    return text if len(text) <= limit else f'{text[:limit]}... ({len(text)} characters)'


def _check_outputs(args: argparse.Namespace) -> None:
    """--json and --plot are checked before any work: a long fit must not end in 'cannot write'."""
    for option in ('json', 'plot'):
        value = getattr(args, option, None)
        if value is None:
            continue
        path = Path(value)
        if option == 'plot' and path.suffix.lower().lstrip('.') not in PLOT_FORMATS:
            raise SysidError(f'--plot {_short(value)}: give a file name ending in one of .{", .".join(PLOT_FORMATS)}')
        parent = path.parent
        if not parent.is_dir():
            raise SysidError(f'--{option} {_short(value)}: directory {_short(parent)} does not exist')
        if path.is_dir():
            raise SysidError(f'--{option} {_short(value)} is a directory')


def load_records(args: argparse.Namespace, model: PitchPlaneModel) -> tuple[list[Any], list[tuple[float, float]] | None]:
    """The log of ``args.log`` (through ``--format`` if given), cut to its spans; warnings printed.

    Returns the records to fit (one per span, or the whole log) and the spans (None: whole log).
    """
    from .io.log_format import read_log_format, speed_note, submerged_spans
    from .io.logs import read_log

    fmt = read_log_format(args.format) if getattr(args, 'format', None) else None
    record = read_log(args.log, fmt, **_topic_options(args))
    # e.g. a file cut short (what was recovered), duplicate stamps (what was kept), rows left out
    note = speed_note(record.speed, model.vehicle.speed)
    for text in (*record.notes, *([note] if note else [])):
        print(f'warning: {text}', file=sys.stderr, flush=True)
    spans, why = _spans(args, fmt, record, submerged_spans)
    if spans is None:
        return [record], None
    records = [record.between(a, b) for a, b in spans]
    print(f'spans fitted ({why}): ' + ', '.join(f'{a:g}-{b:g} s' for a, b in spans), file=sys.stderr, flush=True)
    return records, spans


def _spans(args: argparse.Namespace, fmt: Any, record: Any, submerged_spans: Any) -> tuple[list[tuple[float, float]] | None, str]:
    if getattr(args, 'span', None):
        spans = [_span(text) for text in args.span]
        return sorted(spans), 'as given'
    text = getattr(args, 'submerged', None)
    if text == 'off' or (text is None and (fmt is None or fmt.submerged is None)):
        return None, ''
    depth, minimum = _submerged_option(text) if text is not None else fmt.submerged
    spans = submerged_spans(record, depth, minimum)
    if not spans:
        raise SysidError(f'{args.log}: no span stays at depth >= {depth:g} m for {minimum:g} s or more; nothing to fit '
                         '(--submerged off fits the whole log)')
    return spans, f'submerged: depth >= {depth:g} m for >= {minimum:g} s'


def _span(text: str) -> tuple[float, float]:
    try:
        start, end = (float(v) for v in text.split(':'))
    except ValueError:
        raise SysidError(f'--span must be START:END in seconds, got {text!r}') from None
    if not (math.isfinite(start) and math.isfinite(end) and end > start):
        raise SysidError(f'--span {text}: END must be after START (finite seconds)')
    return start, end


def _submerged_option(text: str) -> tuple[float, float]:
    parts = text.split(':')
    try:
        depth, minimum = float(parts[0]), float(parts[1]) if len(parts) > 1 else 5.0
    except ValueError:
        raise SysidError(f"--submerged must be DEPTH[:SECONDS] (m, s) or 'off', got {text!r}") from None
    if len(parts) > 2 or not (math.isfinite(depth) and depth > 0 and math.isfinite(minimum) and minimum > 0):
        raise SysidError(f"--submerged must be DEPTH[:SECONDS] with both positive, or 'off', got {text!r}")
    return depth, minimum


def _topic_options(args: argparse.Namespace | None) -> dict[str, Any]:
    if args is None:
        return {}
    keys = ('elevator_topic', 'pitch_topic', 'depth_topic')
    return {k: getattr(args, k) for k in keys if getattr(args, k, None)}


def cmd_fit(args: argparse.Namespace) -> int:
    vehicle = _vehicle(args.vehicle)
    model = PitchPlaneModel(vehicle)
    records, spans = load_records(args, model)
    initial = _initial(args.init, model)
    free = _names(args.free, model.parameter_names, '--free') or list(COEFFICIENT_NAMES)
    estimated = 'auto' if args.estimate_initial is None else _names(args.estimate_initial, INITIAL_STATE_NAMES, '--estimate-initial')
    estimator = OutputErrorEstimator(model, free=free, estimate_initial_state=estimated, step_rule=args.step_rule,
                                     max_iterations=args.max_iterations, hold=args.hold, weights=_weights(args.weights),
                                     intervals=args.intervals, horizons='auto' if args.continuation == 'auto' else None,
                                     segments=_segments(args.segments), priors=_priors(args.priors, model))
    progress = None if args.quiet else _progress
    result = estimator.fit(records, initial, progress=progress)
    _print_fit(result, initial)
    extra: dict[str, Any] = {'spans': _spans_json(spans)}
    try:
        from .core.linear import linear_summary

        summary = linear_summary(model, result.values)
        print(summary.format())
        extra['linear_summary'] = {'poles': [[float(z.real), float(z.imag)] for z in summary.poles],
                                   'characteristic': [float(c) for c in summary.characteristic],
                                   'verdict': summary.verdict}
    except SysidError as err:
        print(f'linear summary unavailable: {err}')
    if args.json:
        _write_json(args.json, result_to_json(result, model, extra))
    if args.plot:
        from .plots import plot_fit

        plot_fit(args.plot, records, result, title=f'fit of {args.log}')
    return EXIT_OK if result.converged else EXIT_NOT_CONVERGED


def _priors(path: str | None, model: PitchPlaneModel) -> dict[str, tuple[float, float]] | None:
    if not path:
        return None
    from .io.yaml_file import read_priors

    return read_priors(path, model.parameter_names)


def _weights(text: str) -> str | tuple[float, float]:
    if text in ('noise', 'paper'):
        return text
    try:
        pitch, depth = (float(v) for v in text.split(','))
    except ValueError:
        msg = f"--weights: expected 'noise', 'paper' or W_PITCH,W_DEPTH, got {text!r}"
        raise SysidError(msg) from None
    return pitch, depth


def _segments(text: str) -> str | float | None:
    if text in ('auto', 'off'):
        return None if text == 'off' else 'auto'
    try:
        return float(text)
    except ValueError:
        msg = f"--segments: expected 'auto', 'off' or seconds, got {text!r}"
        raise SysidError(msg) from None


def _print_fit(result: FitResult, initial: dict[str, float] | None) -> None:
    pct = f'{100 * result.level:g} % interval'
    print(f'{"parameter":<12}{"initial":>13}{"fitted":>14}{"std":>11}  {pct:<27}{"+-":>8}  method')
    for k, (n, v, s) in enumerate(zip(result.parameter_names, result.values, result.std)):
        start = initial.get(n, float('nan')) if initial else float('nan')
        if n not in result.free:
            print(f'{n:<12}{start:>13.6g}{v:>14.6g}{s:>11.2g}  (fixed)')
            continue
        iv = result.intervals[k] if result.intervals else None
        if iv is None or iv.method == 'none':
            print(f'{n:<12}{start:>13.6g}{v:>14.6g}{s:>11.2g}  (undetermined)')
            continue
        rel = relative_half_width(iv, float(v))
        span = f'[{iv.low:.4g}, {iv.high:.4g}]'
        print(f'{n:<12}{start:>13.6g}{v:>14.6g}{s:>11.2g}  {span:<27}{100 * rel:>7.3g}%  {iv.method}')
    stages = len(result.stage_iterations)
    over = f' over {stages} continuation stages, {result.stage_iterations[-1]} in the last' if stages > 1 else ''
    print(f'cost {result.cost_initial:.4g} -> {result.cost:.4g} in {result.iterations} iterations{over} '
          f'({result.elapsed_s:.3f} s); converged: {result.converged} ({result.message})')
    print(f'how: {result.strategy}')
    print(f'fit percent: pitch {result.fit_percent["pitch"]:.3f}, depth {result.fit_percent["depth"]:.3f}')
    print(f'determination: {result.determination}')
    for warning in result.warnings:
        print(f'warning: {warning}')


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .core.table1 import reproduce_table1

    progress = None if args.quiet else (lambda rule, i, c: print(f'{rule}: iteration {i:4d}  cost {c:.6e}', file=sys.stderr, flush=True))
    table = reproduce_table1(progress=progress)
    print(table.format())
    model = PitchPlaneModel()
    if args.json:
        doc = {rule: result_to_json(fit, model) for rule, fit in table.fits.items()}
        doc['cost_true'] = table.cost_true
        doc['iterations_to_reach_cost_true'] = {r: table.iterations_to_reach(r, table.cost_true) for r in table.fits}
        doc['identifiability'] = {'condition_number': table.identifiability.condition_number,
                                  'poorly_determined': table.identifiability.poorly_determined}
        doc['eq17'] = {'iterations': table.eq17.result.iterations, 'cost': table.eq17.result.cost,
                       'coefficients': {n: {'value': table.eq17.coefficients[n], 'std': table.eq17.coefficient_std[n]}
                                        for n in COEFFICIENT_NAMES}}
        _write_json(args.json, doc)
    if args.plot:
        from .plots import plot_fit

        plot_fit(args.plot, [table.record], table.fits['lm'], title='Table 1 reproduction (LM fit from eta0)')
    return EXIT_OK


def cmd_simulate(args: argparse.Namespace) -> int:
    from .core.autopilot import DepthAutopilot, simulate_closed_loop
    from .io.csv_log import write_csv_log

    vehicle = _vehicle(args.vehicle)
    model = PitchPlaneModel(vehicle)
    p = model.parameter_vector(_initial(args.coefficients, model))
    autopilot = DepthAutopilot(model, p)
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise SysidError(f'--duration must be positive seconds, got {args.duration}')
    _check_simulate_options(args)
    run = simulate_closed_loop(model, p, autopilot, args.duration, depth_change=args.depth_change,
                               noise_std=(args.pitch_noise, args.depth_noise), sample_every=args.sample_every,
                               decimals=args.decimals, seed=args.seed, truth_step=args.truth_step)
    write_csv_log(args.out, run.record)
    print(f'wrote {args.out}: {len(run.record)} rows, {run.record.n_measurements} measurements')
    return EXIT_OK


def _check_simulate_options(args: argparse.Namespace) -> None:
    """Name the first bad option of ``simulate`` (argparse only checks the types)."""
    for flag, value in (('--pitch-noise', args.pitch_noise), ('--depth-noise', args.depth_noise)):
        if not (value >= 0 and math.isfinite(value)):
            raise SysidError(f'{flag} must be a finite standard deviation >= 0, got {value}')
    if args.sample_every < 1:
        raise SysidError(f'--sample-every must be an integer >= 1 (every n-th row measured), got {args.sample_every}')
    if args.decimals < 0:
        raise SysidError(f'--decimals must be >= 0, got {args.decimals}')
    if args.seed < 0:
        raise SysidError(f'--seed must be >= 0, got {args.seed}')
    if not 0 < args.truth_step <= 0.05:
        raise SysidError(f'--truth-step must be positive and at most the 20-Hz control period 0.05 s, got {args.truth_step:g}')


#: Most worker processes of diagnose and batch (each starts a copy of this process).
MAX_WORKERS = 32


def _check_workers(workers: int) -> None:
    if not 1 <= workers <= MAX_WORKERS:
        raise SysidError(f'--workers must be from 1 to {MAX_WORKERS}, got {workers}')


def _spans_json(spans: list[tuple[float, float]] | None) -> list[list[float]] | None:
    return [list(span) for span in spans] if spans else None


def cmd_diagnose(args: argparse.Namespace) -> int:
    from .core.diagnosis import diagnose

    if not (args.segment >= 0 and math.isfinite(args.segment)):
        raise SysidError(f'--segment must be seconds > 0, or 0 for the whole log, got {args.segment}')
    _check_workers(args.workers)
    vehicle = _vehicle(args.vehicle)
    model = PitchPlaneModel(vehicle)
    records, spans = load_records(args, model)
    initial = _initial(args.init, model)
    candidates = _names(args.candidates, tuple(_library()), '--candidates') or None
    free = _names(args.free, model.parameter_names, '--free')
    options: dict[str, Any] = {'free': free} if free else {}
    priors = _priors(args.priors, model)
    if priors:
        options['priors'] = priors
    print(f'diagnosing {args.log}: base fit, residual tests, candidate effects ...', file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    level = {} if args.alpha is None else {'alpha': args.alpha}
    d = diagnose(records, model, initial, candidates=candidates, **level, max_effects=args.max_effects,
                 estimator_options=options or None, segment=args.segment if args.segment > 0 else None, workers=args.workers)
    elapsed = time.perf_counter() - t0
    print(_format_diagnosis(d))
    print(f'({elapsed:.1f} s)')
    if args.json:
        _write_json(args.json, {**_diagnosis_json(d, model, elapsed), 'spans': _spans_json(spans)})
    if args.plot:
        from .plots import plot_diagnosis

        plot_diagnosis(args.plot, d, title=f'diagnosis of {args.log}')
    return EXIT_OK


def _library() -> list[str]:
    from .core.effects import EFFECT_LIBRARY

    return list(EFFECT_LIBRARY)


def _format_diagnosis(d) -> str:
    b, a = d.before, d.after
    lines = [f'verdict: {d.verdict}' + (f" (effects: {', '.join(e.name for e in d.effects)})" if d.effects else '')
             + (f'; {d.note}' if d.note else '')]
    for name, others in d.alternatives.items():
        if others:
            lines.append(f'  {name}: these data cannot tell it from {", ".join(others)}'
                         ' (BIC within 6, or a BIC gap the Vuong test does not find significant)')
    lines.append(f'weighted as noise of pitch {d.weights[0] ** -0.5:.3g} rad, depth {d.weights[1] ** -0.5:.3g} m (1 sigma)')
    lines.append(f'{"":<22}{"before":>14}{"after":>14}')
    lines.append(f'{"cost (Eq. 8)":<22}{b.cost:>14.5g}{a.cost:>14.5g}')
    for name, unit, scale in (('pitch', 'deg', 57.29577951308232), ('depth', 'm', 1.0)):
        lines.append(f'{"RMS " + name + " (" + unit + ")":<22}{b.rms[name] * scale:>14.4g}{a.rms[name] * scale:>14.4g}')
        lines.append(f'{"fit % " + name:<22}{b.fit_percent[name]:>14.3f}{a.fit_percent[name]:>14.3f}')
        lines.append(f'{"whiteness p " + name:<22}{b.p_value[name]:>14.3g}{a.p_value[name]:>14.3g}')
    lines.append(f'{"AIC":<22}{b.aic:>14.6g}{a.aic:>14.6g}')
    lines.append(f'{"BIC":<22}{b.bic:>14.6g}{a.bic:>14.6g}')
    if d.candidates:
        lines.append('candidates (round, effect, residual correlation, LR statistic, p-value, cost):')
        for c in sorted(d.candidates, key=lambda c: (c.round, c.p_value)):
            lines.append(f'  {c.round}  {c.name:<22}{c.residual_correlation:>8.3f}{c.statistic:>12.4g}{c.p_value:>11.3g}'
                         f'{c.cost:>13.5g}  {c.message[:50]}')
    for effect in d.effects:
        for n in effect.parameter_names:
            k = d.final.parameter_names.index(n)
            lines.append(f'  {n} = {d.final.values[k]:.6g} +- {d.final.std[k]:.2g}')
    return '\n'.join(lines)


def _diagnosis_json(d, model: PitchPlaneModel, elapsed: float) -> dict[str, Any]:
    def summary(s) -> dict[str, Any]:
        return {'cost': json_number(s.cost), 'rms': s.rms, 'fit_percent': {k: json_number(v) for k, v in s.fit_percent.items()},
                'aic': json_number(s.aic), 'bic': json_number(s.bic), 'whiteness_p': s.p_value, 'white': s.white}

    def coefficients(result) -> dict[str, Any]:
        return {n: {'value': json_number(v), 'std': json_number(sd)} for n, v, sd in zip(result.parameter_names, result.values, result.std)}

    return {
        'verdict': d.verdict,
        'note': d.note,
        'effect': d.effect,
        'effects': [e.name for e in d.effects],
        'alternatives': d.alternatives,
        'noise_sigma': {'pitch': json_number(d.weights[0] ** -0.5), 'depth': json_number(d.weights[1] ** -0.5)},
        'frequency_trials': json_number(d.frequency_trials),
        'absorbed': {a.effect: {'r2': json_number(a.r2), 'shift_in_std': dict(zip(a.coefficients, a.shift))} for a in d.absorbed},
        'cost_before': json_number(d.before.cost),
        'cost_after': json_number(d.after.cost),
        'before': summary(d.before),
        'after': summary(d.after),
        'candidates': [{'name': c.name, 'round': c.round, 'statistic': json_number(c.statistic), 'p_value': json_number(c.p_value),
                        'cost': json_number(c.cost), 'residual_correlation': json_number(c.residual_correlation), 'message': c.message,
                        'retried': c.retried}
                       for c in d.candidates],
        'coefficients_base': coefficients(d.base),
        'coefficients': coefficients(d.final),
        'elapsed_s': elapsed,
    }


def cmd_closed_loop(args: argparse.Namespace) -> int:
    from .closed_loop import ClosedLoopOptions, format_running_table, run_closed_loop, running_history

    given = args.truth_effect if args.truth_effect is not None else [DEFAULT_TRUTH_EFFECT]
    effects = tuple(e for e in given if e and e != 'none')
    for option in ('duration', 'real_time_factor', 'window', 'step', 'truth_step'):
        value = getattr(args, option)
        if not (math.isfinite(value) and value > 0):
            raise SysidError(f'--{option.replace("_", "-")} must be a positive number, got {value:g}')
    for option in ('pitch_noise', 'depth_noise'):
        value = getattr(args, option)
        if not (math.isfinite(value) and value >= 0):
            raise SysidError(f'--{option.replace("_", "-")} must be a finite number >= 0, got {value:g}')
    if args.truth_step > 0.05:
        raise SysidError(f'--truth-step must be at most the 20-Hz sample period 0.05 s, got {args.truth_step:g}')
    if args.window > args.duration:
        raise SysidError(f'--window {args.window:g} s is longer than --duration {args.duration:g} s: no window would be fitted')
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    priors = _main_job_priors(args.priors, out)
    options = ClosedLoopOptions(out, duration=args.duration, real_time_factor=args.real_time_factor,
                                window=args.window, step=args.step, excitation=args.excitation,
                                pitch_noise=args.pitch_noise, depth_noise=args.depth_noise, truth_step=args.truth_step,
                                domain_id=args.domain_id,
                                truth_effects=effects, seed=args.seed, priors_file=priors[0], diagnose=args.live_diagnosis)
    print(f'closed loop: {args.duration:g} s simulated at {args.real_time_factor:g}x, {args.excitation} excitation, noise '
          f'{args.pitch_noise:g} rad / {args.depth_noise:g} m; the simulated vehicle has {", ".join(effects) or "no effect"} '
          f'that the identifier\'s model lacks; priors: {priors[1]}; logs in {out}', flush=True)
    live, replay = run_closed_loop(options)
    if not live or not replay:
        raise SysidError('no estimate was produced; see the logs in ' + args.out)
    history = running_history(out / 'live_estimates.jsonl')
    print(f'\nlive over DDS: {len(live)} window estimates ({sum(e["converged"] for e in live)} converged), '
          f'{len(history)} running-estimate refits')
    if history:
        print('running estimate of the base model (every non-overlapping window so far, one multiple-shooting fit) '
              'against the truth' + (' - the model lacks the effect, so expect it off; the diagnosis below finds why:'
                                     if effects else ':'))
        print(format_running_table(history, dict(SEED_TRUE)))
        from .plots import plot_running_estimate

        picture = out / 'running_estimate.png'
        plot_running_estimate(picture, history, dict(SEED_TRUE),
                              title='running estimate over DDS' + (f' (the vehicle has {", ".join(effects)}; the model not)' if effects else ''))
        print(f'picture: {picture}')
    else:
        print('running estimate: no refit converged - the identifier\'s model cannot follow these data '
              '(the diagnosis below says what it lacks)')
    replayed = running_history(out / 'replay_estimates.jsonl')
    if history and replayed:
        a, b = history[-1]['coefficients'], replayed[-1]['coefficients']
        gap = max(abs(a[n]['value'] - b[n]['value']) / b[n]['std'] for n in COEFFICIENT_NAMES if b[n]['std'])
        print(f'\noffline replay of the recorded bag: {len(replay)} window estimates, {len(replayed)} running refits '
              f'(live skips windows while a fit runs, the replay none); last running estimates differ by at most '
              f'{gap:.2f} standard errors')
    _diagnose_recording(out / 'closed_loop_bag', effects, priors[2])
    return EXIT_OK


def _main_job_priors(spec: str | None, out: Path) -> tuple[str, str, dict[str, tuple[float, float]]]:
    """(priors file for the identifier, description, priors) for ``closed-loop --priors``."""
    if spec == 'none':
        return '', 'none', {}
    if spec:
        from .io.yaml_file import read_priors

        return spec, spec, read_priors(spec, COEFFICIENT_NAMES)
    # an added-mass estimate as strip theory would give: 10 % off the truth, said to be good to 20 %
    priors = {n: (1.1 * SEED_TRUE[n], 0.2 * abs(SEED_TRUE[n])) for n in ('Z_wdot', 'Z_qdot', 'M_wdot', 'M_qdot')}
    path = out / 'added_mass_priors.yaml'
    path.write_text(''.join(f'{n}: {{value: {v!r}, std: {s!r}}}\n' for n, (v, s) in priors.items()), encoding='utf-8')
    return str(path), 'added mass 10 % off the truth, std 20 % (as from strip theory)', priors


def _diagnose_recording(bag: Path, effects: tuple[str, ...], priors: dict[str, tuple[float, float]]) -> None:
    """The recording traced offline: which effect the model lacks, error before and after."""
    from .core.diagnosis import diagnose
    from .io.bag import read_bag_record

    record = read_bag_record(bag, elevator_topic='/elevator_applied')
    print(f'\ndiagnosis of the recording ({record.duration:.0f} s, the same priors; the simulated vehicle has '
          f'{", ".join(effects) or "no effect"}):', flush=True)
    d = diagnose(record, PitchPlaneModel(), dict(SEED_INITIAL), estimator_options={'priors': priors} if priors else None,
                 workers=2)
    print(_format_diagnosis(d))
    model = d.model
    rows = [f'{"coefficient":<12}{"true":>11}{"base model":>14}{"err/std":>9}{"with effect":>14}{"err/std":>9}']
    for name in COEFFICIENT_NAMES:
        k = model.index(name)
        kb = d.base.parameter_names.index(name)
        b, bs = d.base.values[kb], d.base.std[kb]
        a, as_ = d.final.values[k], d.final.std[k]
        rows.append(f'{name:<12}{SEED_TRUE[name]:>11.4g}{b:>14.4g}{abs(b - SEED_TRUE[name]) / bs:>9.1f}'
                    f'{a:>14.4g}{abs(a - SEED_TRUE[name]) / as_:>9.1f}')
    print('coefficients before and after adding the effect (error in standard errors):')
    print('\n'.join(rows))


def cmd_record(args: argparse.Namespace) -> int:
    if not args.out.strip():
        raise SysidError('record: OUT must name a bag directory to create, got an empty string')
    if not (math.isfinite(args.duration) and args.duration >= 0):
        raise SysidError(f'record: --duration must be a finite number of seconds >= 0, got {args.duration:g}')
    bad = [t for t in args.topics if not t.strip() or any(c in t for c in ',[]') or ' ' in t]
    if bad:
        raise SysidError(f'record: --topics {bad[0]!r} is not a topic name')
    try:
        from .nodes.recorder import main as recorder_main
    except ImportError as err:
        raise SysidError(f'record needs the ROS 2 Python packages (rclpy): {err}; see the README, "Setting up"') from err
    ros_args = ['--ros-args', '-p', f'output:={args.out}', '-p', f'duration:={float(args.duration)}',
                '-p', 'topics:=[' + ','.join(args.topics) + ']']
    code = recorder_main(ros_args)
    return EXIT_ERROR if code == 2 else code  # the node's 'bad parameter' is the command line's error


def cmd_batch(args: argparse.Namespace) -> int:
    from .batch.inputs import find_logs
    from .batch.job import FitOptions
    from .batch.runner import run_batch
    from .batch.store import ResultStore
    from .batch.summary import summary_rows, summary_table
    from .plots import plot_fleet

    if args.summary:
        store = ResultStore(args.summary)
        rows = summary_rows(store)
        if not rows:
            raise SysidError(f'{args.summary}: no results in {store.logs}')
        print(summary_table(rows))
        return EXIT_OK
    if not args.inputs or not args.out:
        raise SysidError('batch: give INPUT... and --out DIR (or --summary DIR)')
    if args.workers is not None:
        _check_workers(args.workers)
    model = PitchPlaneModel(_vehicle(args.vehicle))  # checked here, read again on each worker
    free = tuple(_names(args.free, model.parameter_names, '--free'))
    for option in ('format', 'priors'):
        value = getattr(args, option)
        if value and not Path(value).is_file():
            raise SysidError(f'--{option} {value}: no such file')
    if args.init not in ('seed', 'true'):
        _initial(args.init, model)
    options = FitOptions(vehicle=args.vehicle, init=args.init, free=free, weights=_weights(args.weights), priors=args.priors,
                         intervals=args.intervals, max_iterations=args.max_iterations, format=args.format,
                         diagnose=args.diagnose)
    logs = find_logs(args.inputs)
    store = ResultStore(args.out)
    report = run_batch(logs, options, store, workers=args.workers, scheduler=args.scheduler, force=args.force, quiet=args.quiet)
    for log, first in report.duplicates:
        print(f'warning: {log} has the same content as {first}: fitted once', file=sys.stderr)
    csv_path, parquet_path = store.write_tables(report.keys)
    rows = summary_rows(store, report.keys)
    timed = all(r.get('start_time') is not None for r in rows)
    plot_fleet(store.directory / 'summary.png', sorted(rows, key=lambda r: r['start_time']) if timed else rows,
               title=f'batch of {len(rows)} logs', order='log start time' if timed else 'input order')
    print(summary_table(rows))
    print(f'{len(logs)} inputs, {len(report.keys)} logs ({report.skipped} already done, {len(report.duplicates)} duplicates) '
          f'in {report.elapsed_s:.1f} s; wrote {csv_path}, {parquet_path}, {store.directory / "summary.png"}')
    # like fit: 0 when every log converged, 3 when the batch finished with some logs not converged or in error
    return EXIT_OK if set(report.statuses) <= {'ok'} else EXIT_NOT_CONVERGED


def cmd_echo(args: argparse.Namespace) -> int:
    from .nodes.echo import echo

    return echo(args.topic, count=args.count, timeout=args.timeout, wait=args.wait)


def _log_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--format', help='YAML format file for a logger layout (delimiter, header, columns, units, sign, '
                                         'missing, resolution, submerged); see config/formats/')
    parser.add_argument('--span', action='append', help='START:END (s) of the log to fit; repeatable (each span its own record)')
    parser.add_argument('--submerged', help="fit only where depth >= DEPTH m for >= SECONDS (default 5): DEPTH[:SECONDS], "
                                            "or 'off' (default: the format file's submerged key, else off)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='vehicle-sysid', description='Identify pitch-plane hydrodynamic coefficients of an underwater vehicle.')
    parser.add_argument('--version', action='version', version=f'%(prog)s {__version__}')
    sub = parser.add_subparsers(dest='command', required=True)

    fit = sub.add_parser('fit', help='fit the coefficients to a log (CSV, rosbag2 directory or .mcap)')
    fit.add_argument('log')
    fit.add_argument('--vehicle', help='vehicle YAML (default: the seed torpedo)')
    fit.add_argument('--init', default='seed', help="initial coefficients: 'seed' (the paper's eta0), 'true' or a YAML file")
    fit.add_argument('--free', help='comma-separated parameters to estimate (default: all 10 coefficients)')
    fit.add_argument('--estimate-initial', help='initial states to estimate, from chi0,theta0,q0,xi0 (default: all four; '
                     'one noisy first sample taken as exact biases the fit)')
    fit.add_argument('--weights', default='noise',
                     help="'noise' (1 / each output's noise variance, estimated from the log; default), 'paper' "
                          "(a22 = 25, a44 = 1) or W_PITCH,W_DEPTH per rad^2 and m^2")
    fit.add_argument('--intervals', choices=INTERVAL_METHODS, default='auto',
                     help='95 %% intervals: auto = linearised where a check at both ends holds, profile likelihood elsewhere')
    fit.add_argument('--priors', help='YAML of Gaussian priors NAME: {value: v, std: s} (a coefficient with a prior is estimated)')
    fit.add_argument('--continuation', choices=('auto', 'off'), default='auto',
                     help='fit growing spans of the record before the whole (auto), or the whole record only')
    fit.add_argument('--segments', default='auto',
                     help="multiple shooting: 'auto' (cut where the vehicle's unstable pole would make a long fit drift), "
                          "'off', or seconds")
    fit.add_argument('--step-rule', choices=STEP_RULES, default='lm')
    fit.add_argument('--hold', choices=('zoh', 'linear'), default='zoh', help='elevator between log rows')
    fit.add_argument('--max-iterations', type=int, default=200)
    fit.add_argument('--json', help='write the result as JSON')
    fit.add_argument('--plot', help='write a PNG of measured vs fitted, residuals and cost')
    fit.add_argument('--elevator-topic')
    fit.add_argument('--pitch-topic')
    fit.add_argument('--depth-topic')
    _log_options(fit)
    fit.add_argument('-q', '--quiet', action='store_true', help='no per-iteration progress on stderr')
    fit.set_defaults(func=cmd_fit)

    rep = sub.add_parser('reproduce', help="reproduce the seed paper's results")
    rep.add_argument('what', choices=('table1',))
    rep.add_argument('--json')
    rep.add_argument('--plot')
    rep.add_argument('-q', '--quiet', action='store_true')
    rep.set_defaults(func=cmd_reproduce)

    sim = sub.add_parser('simulate', help='write a CSV log of a simulated closed-loop depth change')
    sim.add_argument('out')
    sim.add_argument('--vehicle')
    sim.add_argument('--coefficients', default='true', help="'true' (eta_T), 'seed' or a YAML file")
    sim.add_argument('--duration', type=float, default=5.0)
    sim.add_argument('--depth-change', type=float, default=6.096, help='m, positive down')
    sim.add_argument('--pitch-noise', type=float, default=0.0, help='rad (1 sigma)')
    sim.add_argument('--depth-noise', type=float, default=0.0, help='m (1 sigma)')
    sim.add_argument('--sample-every', type=int, default=4)
    sim.add_argument('--decimals', type=int, default=4)
    sim.add_argument('--seed', type=int, default=0)
    sim.add_argument('--truth-step', type=float, default=0.005,
                     help="the simulated truth's largest RK4 step (s; the fits integrate at 0.05 s)")
    sim.set_defaults(func=cmd_simulate)

    diag = sub.add_parser('diagnose', help='fit, test the residual, trace it to a missing effect, report before and after')
    diag.add_argument('log')
    diag.add_argument('--vehicle')
    diag.add_argument('--init', default='seed')
    diag.add_argument('--priors', help='YAML of Gaussian priors NAME: {value: v, std: s} for every fit of the diagnosis')
    diag.add_argument('--free', help='comma-separated coefficients to estimate (default: all 10; hold the added-mass terms '
                      'Z_wdot,Z_qdot,M_wdot,M_qdot at --init when known, or constant forces are absorbed by them)')
    diag.add_argument('--candidates', help='comma-separated library effects to consider (default: all)')
    diag.add_argument('--alpha', type=float, help='whiteness and significance level (default 0.01)')
    diag.add_argument('--max-effects', type=int, default=3)
    diag.add_argument('--workers', type=int, default=2, help='processes refitting candidates in parallel (default 2)')
    diag.add_argument('--segment', type=float, default=5.0, help='fit the log as segments of this many seconds (0: whole)')
    diag.add_argument('--json')
    diag.add_argument('--plot')
    diag.add_argument('--elevator-topic')
    diag.add_argument('--pitch-topic')
    diag.add_argument('--depth-topic')
    _log_options(diag)
    diag.set_defaults(func=cmd_diagnose)

    loop = sub.add_parser('closed-loop', help='run simulator, autopilot, identifier and recorder as ROS 2 processes, then replay the bag')
    loop.add_argument('--out', default='out/closed_loop')
    loop.add_argument('--duration', type=float, default=30.0, help='simulated seconds')
    loop.add_argument('--real-time-factor', type=float, default=2.0)
    loop.add_argument('--window', type=float, default=5.0)
    loop.add_argument('--step', type=float, default=2.5)
    loop.add_argument('--excitation', default='prbs', choices=('none', 'doublet', '3-2-1-1', 'prbs'))
    loop.add_argument('--pitch-noise', type=float, default=0.0005, help='rad, 1 sigma')
    loop.add_argument('--depth-noise', type=float, default=0.005, help='m, 1 sigma')
    loop.add_argument('--truth-step', type=float, default=0.005,
                      help="the simulated truth's largest RK4 step (s; the identifier's model integrates at 0.05 s)")
    loop.add_argument('--truth-effect', action='append',
                      help="an effect the simulated vehicle has and the identifier's model lacks, NAME=P:V "
                           "(default actuator_lag=tau_servo:0.15; 'none' for none); repeatable")
    loop.add_argument('--seed', type=int, default=0, help='noise seed')
    loop.add_argument('--priors', help="priors YAML (NAME: {value, std}) for the identifier and the diagnosis; 'none' "
                                       "for none (default: added mass 10 %% off the truth, std 20 %%)")
    loop.add_argument('--live-diagnosis', action='store_true', help='also diagnose every window in the identifier node')
    loop.add_argument('--domain-id', type=int)
    loop.set_defaults(func=cmd_closed_loop)

    rec = sub.add_parser('record', help='record topics to a rosbag2 directory (MCAP) without ros2 bag')
    rec.add_argument('out')
    rec.add_argument('--topics', nargs='+', default=['/pitch_depth', '/elevator', '/elevator_applied', '/coefficient_estimate'])
    rec.add_argument('--duration', type=float, default=0.0, help='wall seconds (0: until Ctrl-C)')
    rec.set_defaults(func=cmd_record)

    batch = sub.add_parser('batch', help='fit (and diagnose) many logs on Dask: results.csv/.parquet, one JSON per log, summary.png')
    batch.add_argument('inputs', nargs='*', metavar='INPUT', help='CSV logs, bag directories, .mcap files, directories or globs')
    batch.add_argument('--out', help='output directory (re-running skips logs already done)')
    batch.add_argument('--workers', type=int, help='worker processes of the embedded cluster (default: the cores)')
    batch.add_argument('--scheduler', help='address of a running Dask scheduler (tcp://host:8786) instead of an embedded cluster')
    batch.add_argument('--diagnose', action='store_true', help='also diagnose each log (verdict and effect columns)')
    batch.add_argument('--force', action='store_true', help='refit logs already done')
    batch.add_argument('--summary', metavar='DIR', help='print the table of a finished batch and exit')
    batch.add_argument('--vehicle')
    batch.add_argument('--init', default='seed')
    batch.add_argument('--free')
    batch.add_argument('--weights', default='noise')
    batch.add_argument('--priors')
    batch.add_argument('--intervals', choices=INTERVAL_METHODS, default='auto')
    batch.add_argument('--max-iterations', type=int, default=200)
    batch.add_argument('--format', help='YAML format file for every log (see fit --format)')
    batch.add_argument('-q', '--quiet', action='store_true', help='no progress bar')
    batch.set_defaults(func=cmd_batch)

    echo = sub.add_parser('echo', help='print the messages on a topic, as ros2 topic echo does')
    echo.add_argument('topic')
    echo.add_argument('--count', type=int, default=0, help='stop after this many messages')
    echo.add_argument('--timeout', type=float, default=0.0, help='stop after this many seconds')
    echo.add_argument('--wait', type=float, default=10.0, help='how long to wait for the topic to appear')
    echo.set_defaults(func=cmd_echo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _check_outputs(args)
        return int(args.func(args))
    except SysidError as err:
        print(f'ERROR: {err}', file=sys.stderr)
        return EXIT_ERROR
    except OSError as err:  # a file the system refused: name too long, no space, no permission
        where = f'{_short(err.filename)}: ' if err.filename else ''
        print(f'ERROR: {where}{err.strerror or err}', file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print('ERROR: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
