"""What a worker does with one log: read, fit (and diagnose), and return plain data.

Nothing here raises for a bad log: a log that cannot be read or fitted is a result with
``status: error`` and the one-line message the command line would print.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ..core import kernel
from ..core.coefficients import COEFFICIENT_NAMES, SEED_INITIAL, SEED_TRUE
from ..core.errors import SysidError
from ..core.estimation import OutputErrorEstimator
from ..core.model import PitchPlaneModel
from ..core.vehicle import SEED_TORPEDO

__all__ = ['FitOptions', 'process_log']


@dataclass(frozen=True)
class FitOptions:
    """The fit options of a batch (as ``vehicle-sysid fit`` takes them); files are read on the worker."""

    vehicle: str | None = None
    init: str = 'seed'
    free: tuple[str, ...] = ()
    weights: str | tuple[float, float] = 'noise'
    priors: str | None = None
    intervals: str = 'auto'
    max_iterations: int = 200
    format: str | None = None
    diagnose: bool = False

    def text(self) -> str:
        """A canonical text of the options (part of each log's key: other options, other results)."""
        return json.dumps(asdict(self), sort_keys=True)


def process_log(path: str, options: FitOptions) -> dict[str, Any]:
    """Fit (and with ``options.diagnose`` diagnose) one log; the log's JSON document with a ``row`` for the tables."""
    start = time.perf_counter()
    kernel.warm(compile=False)  # a worker's first log loads the compiled simulation (if ever compiled here)
    try:
        doc = _fit(Path(path), options)
        status = 'ok' if doc['converged'] else 'not_converged'
        error = ''
    except SysidError as err:
        doc, status, error = {}, 'error', str(err)
    except Exception as err:  # a defect, not the user's input: still one row, never a stopped batch
        doc, status, error = {}, 'error', f'internal error ({type(err).__name__}: {err})'
    doc['row'] = _row(path, status, error, doc, time.perf_counter() - start)
    return doc


def _fit(path: Path, options: FitOptions) -> dict[str, Any]:
    from ..io.log_format import read_log_format
    from ..io.logs import read_log
    from ..io.results import result_to_json
    from ..io.yaml_file import read_coefficients, read_priors, read_vehicle

    vehicle = read_vehicle(options.vehicle) if options.vehicle else SEED_TORPEDO
    model = PitchPlaneModel(vehicle)
    record = read_log(path, read_log_format(options.format) if options.format else None)
    initial = {'seed': SEED_INITIAL, 'true': SEED_TRUE}.get(options.init) or read_coefficients(options.init, model.parameter_names)
    priors = read_priors(options.priors, model.parameter_names) if options.priors else None
    estimator = OutputErrorEstimator(model, free=list(options.free) or list(COEFFICIENT_NAMES), weights=options.weights,
                                     intervals=options.intervals, max_iterations=options.max_iterations, priors=priors)
    result = estimator.fit(record, dict(initial))
    # the log's own clock (a bag's stamps), for ordering a fleet's logs in time; a CSV has none
    doc = result_to_json(result, model, {'log': str(path), 'notes': list(record.notes), 'start_time': record.time_origin})
    if options.diagnose:
        from ..core.diagnosis import diagnose, diagnosis_summary

        summary = diagnosis_summary(diagnose(record, model, dict(initial), estimator_options={'free': list(options.free)} if options.free else None))
        doc['diagnosis'] = {k: summary[k] for k in ('verdict', 'effect', 'effects', 'parameters', 'alternatives') if k in summary}
    return doc


def _row(path: str, status: str, error: str, doc: dict[str, Any], elapsed: float) -> dict[str, Any]:
    """One flat row: log, status, error, cost, converged, iterations, elapsed_s, NAME / NAME_std / NAME_low / NAME_high."""
    row: dict[str, Any] = {'log': str(path), 'status': status, 'error': error, 'cost': doc.get('cost'),
                           'converged': doc.get('converged'), 'iterations': doc.get('iterations'), 'elapsed_s': round(elapsed, 4),
                           'start_time': doc.get('start_time')}
    coefficients = doc.get('coefficients', {})
    for name in COEFFICIENT_NAMES:
        entry = coefficients.get(name, {})
        low, high = (entry.get('interval') or [None, None])
        row.update({name: entry.get('value'), f'{name}_std': entry.get('std'), f'{name}_low': low, f'{name}_high': high})
    diagnosis = doc.get('diagnosis')
    if diagnosis is not None:
        row['verdict'], row['effect'] = diagnosis.get('verdict'), diagnosis.get('effect')
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}
