"""Identification inputs superimposed on the autopilot's command.

Each is a function of time (s) returning rad; zero before ``start``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .errors import ModelError

__all__ = ['make_excitation', 'EXCITATIONS']

EXCITATIONS = ('none', 'doublet', '3-2-1-1', 'prbs')


def make_excitation(kind: str, amplitude: float = 0.05, unit: float = 0.5, start: float = 1.0,
                    seed: int = 0, duration: float = 600.0) -> Callable[[float], float]:
    """An excitation signal.

    Parameters
    ----------
    kind : {'none', 'doublet', '3-2-1-1', 'prbs'}
    amplitude : float
        rad.
    unit : float
        Pulse unit (s): a doublet is +1 for one unit then -1 for one; a 3-2-1-1 is
        +1 for 3 units, -1 for 2, +1 for 1, -1 for 1; a PRBS switches at most every unit.
    """
    if kind not in EXCITATIONS:
        msg = f'excitation must be one of {", ".join(EXCITATIONS)}, got {kind!r}'
        raise ModelError(msg)
    if not (amplitude >= 0 and unit > 0):
        msg = f'excitation needs amplitude >= 0 and unit > 0, got {amplitude!r}, {unit!r}'
        raise ModelError(msg)
    if kind == 'none':
        return lambda t: 0.0
    if kind in ('doublet', '3-2-1-1'):
        pattern = [(1, 1), (1, -1)] if kind == 'doublet' else [(3, 1), (2, -1), (1, 1), (1, -1)]
        edges = np.cumsum([0] + [n for n, _ in pattern]) * unit
        signs = [s for _, s in pattern]

        def pulse(t: float) -> float:
            k = t - start
            for lo, hi, s in zip(edges[:-1], edges[1:], signs):
                if lo <= k < hi:
                    return amplitude * s
            return 0.0

        return pulse
    rng = np.random.default_rng(seed)
    levels = rng.choice([-1.0, 1.0], size=int(duration / unit) + 2)

    def prbs(t: float) -> float:
        k = t - start
        if k < 0:
            return 0.0
        return amplitude * float(levels[min(int(k / unit), levels.size - 1)])

    return prbs
