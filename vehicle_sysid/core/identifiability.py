"""What the data can and cannot determine, and the paper's Eq. (17) remedy.

:func:`analyse_identifiability` takes the weighted sensitivity matrix of a fit
(``FitResult.residual_jacobian``), scales every column by its parameter's magnitude
(so a direction means "relative changes"), and reports its singular values, condition
number, the poorly determined directions written as combinations of coefficients, and
the coefficients whose relative standard error exceeds a threshold.

:func:`fit_eq17` fits the reparametrised model ``dx/dt = C' x + D' delta + M' h(x)``
with ``M'`` fixed at the value implied by given added-mass coefficients, then maps
C', D' back to the 10 coefficients with first-order (delta-method) standard errors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .coefficients import COEFFICIENT_NAMES, EQ17_NAMES, INERTIA_NAMES
from .estimation import FitResult, OutputErrorEstimator
from .model import PitchPlaneModel
from .record import Record

__all__ = ['IdentifiabilityReport', 'analyse_identifiability', 'weak_direction_text', 'fit_eq17', 'Eq17Fit']


@dataclass
class IdentifiabilityReport:
    """SVD of the relative sensitivity matrix at a fit.

    Attributes
    ----------
    names : tuple of str
        Free parameters, in column order.
    singular_values : ndarray
        Descending.
    condition_number : float
    weak_directions : list of list of (name, component)
        For each direction the data cannot size (see :func:`analyse_identifiability`),
        the right singular vector's main components (|component| >= 0.2), largest first.
    poorly_determined : list of str
        Parameters whose relative standard error exceeds ``rel_std_limit``, worst first.
    relative_std : dict
    """

    names: tuple[str, ...]
    singular_values: np.ndarray
    condition_number: float
    weak_directions: list[list[tuple[str, float]]]
    poorly_determined: list[str]
    relative_std: dict[str, float]

    def format(self) -> str:
        lines = [
            f'condition number of the relative sensitivity matrix: {self.condition_number:.3g}',
            'singular values: ' + ' '.join(f'{s:.3g}' for s in self.singular_values),
        ]
        for k, direction in enumerate(self.weak_directions, 1):
            combo = ' '.join(f'{c:+.2f} {n}' for n, c in direction)
            lines.append(f'weak direction {k}: {combo}')
        if self.poorly_determined:
            worst = ', '.join(f'{n} ({self.relative_std[n]:.2g})' for n in self.poorly_determined)
            lines.append(f'not pinned down by these data (relative std, worst first): {worst}')
        else:
            lines.append('every free parameter is determined to within the limit')
        return '\n'.join(lines)


def analyse_identifiability(result: FitResult, rel_std_limit: float = 0.5) -> IdentifiabilityReport:
    """Identifiability of the free parameters of a fit (see module docstring).

    A direction ``v_k`` of relative parameter change is *weak* when the data determine
    its size only to worse than ``rel_std_limit``: ``sigma / s_k > rel_std_limit``,
    with ``sigma^2 = cost / (cells - free)`` the residual variance per weighted cell.
    """
    jac = result.residual_jacobian
    free = result.free
    names = list(result.parameter_names)
    values = np.array([result.values[names.index(n)] if n in names else 1.0 for n in free])
    std = np.array([result.std[names.index(n)] if n in names else np.nan for n in free])
    scale = np.where(np.abs(values) > 0, np.abs(values), 1.0)
    scaled = jac * scale
    _, s, vt = np.linalg.svd(scaled, full_matrices=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else float('inf')
    sigma = np.sqrt(result.cost / max(result.n_cells - len(free), 1))
    weak = []
    for k in np.flatnonzero(sigma > rel_std_limit * s):
        v = vt[k]
        order = np.argsort(-np.abs(v))
        weak.append([(free[j], float(v[j])) for j in order if abs(v[j]) >= 0.2])
    rel = {n: float(sd / abs(v)) if v != 0 else float('inf') for n, v, sd in zip(free, values, std) if n in names}
    poor = [n for n, r in sorted(rel.items(), key=lambda kv: -kv[1]) if not r <= rel_std_limit]
    return IdentifiabilityReport(tuple(free), s, cond, weak, poor, rel)


def weak_direction_text(result: FitResult, names: Sequence[str], rel_std_limit: float = 0.5, most: int = 2) -> str:
    """The fit's weak directions among ``names`` (e.g. the coefficients, not the initial
    states) in one line, '' when there are none: "weak directions (the data do not size
    them): +0.71 M_w +0.70 M_q; ..."."""
    if result.residual_jacobian is None:
        return ''
    keep = set(names)
    parts = []
    for direction in analyse_identifiability(result, rel_std_limit).weak_directions:
        combo = [(n, c) for n, c in direction if n in keep]
        if combo:
            parts.append(' '.join(f'{c:+.2f} {n}' for n, c in combo[:4]))
    if not parts:
        return ''
    return 'weak directions (the data do not size them): ' + '; '.join(parts[:most])


@dataclass
class Eq17Fit:
    """An Eq. (17) fit and its image in the 10 coefficients.

    Attributes
    ----------
    result : FitResult
        The fit in (C', D') with M' fixed.
    coefficients : dict name -> value
    coefficient_std : dict name -> std (inertia coefficients: 0, they are fixed)
    """

    result: FitResult
    coefficients: dict[str, float]
    coefficient_std: dict[str, float]


def fit_eq17(
    records: Record | Sequence[Record],
    inertia: Mapping[str, float],
    initial: Mapping[str, float],
    model: PitchPlaneModel | None = None,
    **estimator_options: object,
) -> Eq17Fit:
    """Fit C' and D' with M' fixed from ``inertia`` (Z_wdot, Z_qdot, M_wdot, M_qdot).

    ``initial`` gives the 10 coefficients the search starts from (their damping and
    control parts are mapped to C', D'); ``inertia`` overrides their added-mass part.
    """
    base = model or PitchPlaneModel()
    m17 = PitchPlaneModel(base.vehicle, base.effects, parametrisation='eq17')
    start = {**dict(initial), **{k: inertia[k] for k in INERTIA_NAMES}}
    p0 = m17.parameter_vector(dict(zip(EQ17_NAMES, m17.eq17_from_coefficients(start))))
    for effect_name in base.parameter_names[base.n_base_parameters:]:
        if effect_name in initial:
            p0[m17.index(effect_name)] = initial[effect_name]
    free = ['C11', 'C13', 'C31', 'C33', 'D11', 'D33', *base.parameter_names[base.n_base_parameters:]]
    options = dict(estimator_options)
    options.setdefault('free', free)
    result = OutputErrorEstimator(m17, **options).fit(records, p0)
    coefficients = m17.coefficients_from_eq17(result.values[:10])
    # delta method: d coefficients / d (C', D') by central differences of the exact map
    free_idx = [m17.index(n) for n in result.free if n in EQ17_NAMES]
    jac = np.zeros((10, len(free_idx)))
    for col, j in enumerate(free_idx):
        h = 1e-6 * max(abs(result.values[j]), 1e-6)
        up, down = result.values[:10].copy(), result.values[:10].copy()
        up[j] += h
        down[j] -= h
        cu, cd = m17.coefficients_from_eq17(up), m17.coefficients_from_eq17(down)
        jac[:, col] = [(cu[n] - cd[n]) / (2 * h) for n in COEFFICIENT_NAMES]
    cov_free = _free_covariance(result, free_idx)
    cov = jac @ cov_free @ jac.T
    std = {n: float(np.sqrt(max(cov[k, k], 0.0))) for k, n in enumerate(COEFFICIENT_NAMES)}
    return Eq17Fit(result, coefficients, std)


def _free_covariance(result: FitResult, free_idx: list[int]) -> np.ndarray:
    std = result.std[free_idx]
    k = len(free_idx)
    corr = result.correlation[:k, :k]
    return corr * np.outer(std, std)
