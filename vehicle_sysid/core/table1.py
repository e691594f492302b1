"""Reproduction of the seed paper's Table 1 (coefficient retrieval from simulated data).

The paper's Fig. 2 input is not tabulated; we generate our own: the
:class:`~vehicle_sysid.core.autopilot.DepthAutopilot` flies the seed torpedo with the
true set eta_T through a 20-ft (6.096 m) relative depth change, its elevator history is
recorded every 0.05 s (the paper's integration step), pitch and depth are kept to four
decimals every 0.2 s over 5 s (N = 26 rows with the one at t = 0), and the fit starts
from the paper's eta0 with the initial state known, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .autopilot import DepthAutopilot, simulate_closed_loop
from .coefficients import COEFFICIENT_NAMES, SEED_INITIAL, SEED_PAPER_OPTIMUM, SEED_TRUE
from .estimation import FitResult, OutputErrorEstimator
from .identifiability import Eq17Fit, IdentifiabilityReport, analyse_identifiability, fit_eq17
from .model import PitchPlaneModel
from .record import Record
from .simulation import simulate

__all__ = ['table1_record', 'Table1', 'reproduce_table1', 'cost_at']


def table1_record(decimals: int | None = 4) -> Record:
    """The pseudo-experimental record of the Table 1 case."""
    model = PitchPlaneModel()
    p_true = model.parameter_vector(SEED_TRUE)
    autopilot = DepthAutopilot(model, p_true)
    run = simulate_closed_loop(model, p_true, autopilot, 5.0, sample_every=4, decimals=decimals, name='table1 (simulated)')
    return run.record


def cost_at(estimator: OutputErrorEstimator, record: Record, coefficients: dict[str, float] | np.ndarray) -> float:
    """Eq. (8) for ``record`` at the given coefficients (initial state from the record)."""
    model = estimator.model
    p = model.parameter_vector(coefficients) if isinstance(coefficients, dict) else np.asarray(coefficients)
    tr = simulate(model, p, record.time, record.elevator, model.initial_state(record.initial_state, record.elevator[0]),
                  max_step=estimator.max_step, hold=estimator.hold)
    diff = (tr.outputs - record.measurements) * np.sqrt(estimator.weights)
    diff = diff[np.isfinite(diff)]
    return float(diff @ diff)


@dataclass
class Table1:
    record: Record
    fits: dict[str, FitResult]
    cost_true: float
    identifiability: IdentifiabilityReport
    eq17: Eq17Fit
    near_optimum: dict[str, FitResult]

    def iterations_to_reach(self, rule: str, target: float) -> int | None:
        """First iteration (counting all continuation stages) whose whole-record cost <= target."""
        fit = self.fits[rule]
        before = sum(fit.stage_iterations[:-1])
        for k, c in enumerate(fit.cost_history):
            if c <= target:
                return before + k
        return None

    def format(self) -> str:
        lm, paper = self.fits['lm'], self.fits['paper']
        rows = [f'{"coefficient":<12}{"eta0":>11}{"LM fit":>13}{"std":>11}{"paper rule":>13}{"std":>11}{"true eta_T":>12}{"paper eta*":>12}']
        for name in COEFFICIENT_NAMES:
            rows.append(
                f'{name:<12}{SEED_INITIAL[name]:>11.6g}{lm.value(name):>13.6g}{lm.std[lm.parameter_names.index(name)]:>11.2g}'
                f'{paper.value(name):>13.6g}{paper.std[paper.parameter_names.index(name)]:>11.2g}'
                f'{SEED_TRUE[name]:>12.6g}{SEED_PAPER_OPTIMUM[name]:>12.6g}'
            )
        rows.append(f'{"cost eps":<12}{lm.cost_initial:>11.3g}{lm.cost:>13.3g}{"":>11}{paper.cost:>13.3g}{"":>11}'
                    f'{self.cost_true:>12.3g}{5.4e-10:>12.3g}')
        rows.append(f'{"iterations":<12}{"":>11}{lm.iterations:>13d}{"":>11}{paper.iterations:>13d}{"":>11}{"":>12}{84:>12d}')
        reach_lm = self.iterations_to_reach('lm', self.cost_true)
        reach_paper = self.iterations_to_reach('paper', self.cost_true)
        eq = self.eq17.result
        near = self.near_optimum
        lines = [
            'Table 1 reproduction: seed torpedo, 20-ft depth change, 5 s, pitch and depth every 0.2 s to 4 decimals',
            *rows,
            f'LM: {lm.message}; {lm.elapsed_s * 1e3:.0f} ms; cost <= cost(eta_T) first at iteration {reach_lm}',
            f'paper rule: {paper.message}; {paper.elapsed_s * 1e3:.0f} ms; cost <= cost(eta_T) first at iteration {reach_paper}',
            '',
            'Identifiability (at the LM fit):',
            self.identifiability.format(),
            '',
            "Eq. (17) reparametrisation: M' fixed at the true inertia values, C' and D' (6) free, LM rule",
            f'{"start":<22}{"10 coefficients":>22}{"Eq. (17)":>22}',
            _compare_row('eta0', lm, eq),
            _compare_row('paper optimum eta*', near['coefficients'], near['eq17']),
            f'{"coefficient":<12}{"Eq17 fit":>13}{"std":>11}{"true eta_T":>12}',
            *[f'{n:<12}{self.eq17.coefficients[n]:>13.6g}{self.eq17.coefficient_std[n]:>11.2g}{SEED_TRUE[n]:>12.6g}' for n in COEFFICIENT_NAMES],
        ]
        return '\n'.join(lines)


def _compare_row(start: str, coefficients: FitResult, eq17: FitResult) -> str:
    a = f'{coefficients.iterations} it, cost {coefficients.cost:.3g}'
    b = f'{eq17.iterations} it, cost {eq17.cost:.3g}'
    return f'{start:<22}{a:>22}{b:>22}'


def reproduce_table1(progress=None) -> Table1:
    """Generate the record, fit it from eta0 with both step rules and with Eq. (17)."""
    record = table1_record()
    model = PitchPlaneModel()
    fits = {}
    for rule in ('lm', 'paper'):
        # the table reports standard errors; profile intervals are vehicle-sysid fit's
        est = OutputErrorEstimator(model, step_rule=rule, max_iterations=500, intervals='linearised')
        fits[rule] = est.fit(record, SEED_INITIAL, progress=(lambda i, c, lam, r=rule: progress(r, i, c)) if progress else None)
    cost_true = cost_at(OutputErrorEstimator(model), record, dict(SEED_TRUE))
    report = analyse_identifiability(fits['lm'])
    eq17 = fit_eq17(record, inertia=SEED_TRUE, initial=SEED_INITIAL, max_iterations=500)
    # the paper's complaint is slow convergence near the minimum: start both forms at its eta*
    near = {
        'coefficients': OutputErrorEstimator(model, max_iterations=500, intervals='linearised').fit(record, SEED_PAPER_OPTIMUM),
        'eq17': fit_eq17(record, inertia=SEED_TRUE, initial=SEED_PAPER_OPTIMUM, max_iterations=500).result,
    }
    return Table1(record, fits, cost_true, report, eq17, near)
