"""Gaussian prior knowledge of coefficients.

A :class:`GaussianPrior` holds a mean and an information matrix (inverse covariance,
possibly singular: no information along some directions).  It enters a fit as residual
rows ``R (c - mean)`` with ``R^T R = information``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .errors import ModelError

__all__ = ['GaussianPrior']


@dataclass(frozen=True)
class GaussianPrior:
    """Mean (n,) and information (n, n) of the coefficients ``names``."""

    names: tuple[str, ...]
    mean: np.ndarray
    information: np.ndarray

    @classmethod
    def independent(cls, priors: Mapping[str, tuple[float, float]]) -> 'GaussianPrior':
        """From ``{name: (value, std)}``, each coefficient on its own."""
        names = tuple(priors)
        std = np.array([priors[n][1] for n in names], dtype=float)
        return cls(names, np.array([priors[n][0] for n in names], dtype=float), np.diag(1.0 / std**2))

    def root(self) -> np.ndarray:
        """R (m, n) with R^T R = information; directions without information give no row."""
        info = (self.information + self.information.T) / 2
        lam, vec = np.linalg.eigh(info)
        keep = lam > 1e-12 * max(float(lam.max(initial=0.0)), 1e-300)
        return (vec[:, keep] * np.sqrt(lam[keep])).T

    def std(self) -> np.ndarray:
        """Marginal standard deviations (inf along directions without information)."""
        info = (self.information + self.information.T) / 2
        lam, vec = np.linalg.eigh(info)
        keep = lam > 1e-12 * max(float(lam.max(initial=0.0)), 1e-300)
        cov = (vec[:, keep] / lam[keep]) @ vec[:, keep].T
        std = np.sqrt(np.maximum(np.diag(cov), 0.0))
        loose = np.any(np.abs(vec[:, ~keep]) > 1e-8, axis=1) if (~keep).any() else np.zeros(len(self.names), dtype=bool)
        return np.where(loose, np.inf, std)

    def widened(self, factor: float) -> 'GaussianPrior':
        """The same mean with the information multiplied by ``factor`` (<= 1: forgetting)."""
        if not (0 <= factor <= 1 and math.isfinite(factor)):
            msg = f'widening factor must be between 0 and 1, got {factor!r}'
            raise ModelError(msg)
        return GaussianPrior(self.names, self.mean.copy(), self.information * factor)
