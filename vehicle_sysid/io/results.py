"""The ``fit --json`` document of a fit result (also each log's file in a batch)."""

from __future__ import annotations

from typing import Any

from ..core.estimation import INITIAL_STATE_NAMES, FitResult
from ..core.model import PitchPlaneModel
from ..core.uncertainty import relative_half_width
from .json_number import json_number

__all__ = ['result_to_json']


def _coefficient_json(result: FitResult, k: int) -> dict[str, Any]:
    doc: dict[str, Any] = {'value': json_number(result.values[k]), 'std': json_number(result.std[k])}
    if result.intervals:
        iv = result.intervals[k]
        doc['interval'] = [json_number(iv.low), json_number(iv.high)]
        doc['interval_method'] = iv.method
        doc['relative_half_width'] = json_number(relative_half_width(iv, float(result.values[k])))
    return doc


def result_to_json(result: FitResult, model: PitchPlaneModel, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``fit --json`` document (non-finite numbers become null)."""
    doc: dict[str, Any] = {
        'coefficients': {n: _coefficient_json(result, k) for k, n in enumerate(result.parameter_names)},
        'free': list(result.free),
        'level': result.level,
        'cost': json_number(result.cost),
        'cost_initial': json_number(result.cost_initial),
        'iterations': result.iterations,
        'converged': bool(result.converged),
        'message': result.message,
        'gap_chi2': json_number(result.gap_chi2),
        'determination': result.determination,
        'strategy': result.strategy,
        'segments': [[float(a), float(b)] for a, b in result.segments],
        'warnings': list(result.warnings),
        'elapsed_s': result.elapsed_s,
        'fit_percent': {k: json_number(v) for k, v in result.fit_percent.items()},
        'initial_states': [dict(zip(INITIAL_STATE_NAMES, map(float, x))) for x in result.initial_states],
        'step_rule': result.step_rule,
        'vehicle': model.vehicle.name,
    }
    doc.update(extra or {})
    return doc
