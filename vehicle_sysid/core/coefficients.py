"""Names and reference values of the seed paper's hydrodynamic coefficients (Table 1)."""

from __future__ import annotations

from types import MappingProxyType
from typing import Mapping

__all__ = ['COEFFICIENT_NAMES', 'INERTIA_NAMES', 'SEED_INITIAL', 'SEED_TRUE', 'SEED_PAPER_OPTIMUM', 'EQ17_NAMES']

#: The 10 coefficients in the paper's order (nondimensional, primes dropped).
COEFFICIENT_NAMES: tuple[str, ...] = (
    'Z_wdot', 'Z_qdot', 'M_wdot', 'M_qdot', 'Z_w', 'Z_q', 'M_w', 'M_q', 'Z_de', 'M_de',
)

#: The added-mass ("inertia") group that the paper found poorly determined.
INERTIA_NAMES: tuple[str, ...] = ('Z_wdot', 'Z_qdot', 'M_wdot', 'M_qdot')

#: Parameters of the Eq. (17) form dx/dt = C' x + D' delta_e + M' h(x); indices 1 = chi, 3 = q
#: as in the paper's Table 3.
EQ17_NAMES: tuple[str, ...] = ('C11', 'C13', 'C31', 'C33', 'D11', 'D33', 'M11', 'M13', 'M31', 'M33')


def _table(values: tuple[float, ...]) -> Mapping[str, float]:
    return MappingProxyType(dict(zip(COEFFICIENT_NAMES, values)))


#: Table 1, initial set eta0.
SEED_INITIAL = _table((-0.04, -0.0015, 0.0, -0.0003, -0.03, -0.013, 0.009, -0.01, -0.007, -0.001))
#: Table 1, true set eta_T.
SEED_TRUE = _table((-0.03091, -0.001132, -0.001132, -0.002019, -0.0288, -0.01014, 0.01329, -0.006589, -0.00602, -0.00220))
#: Table 1, the paper's optimum eta* after 84 iterations (for comparison only).
SEED_PAPER_OPTIMUM = _table((-0.03513, -0.000952, 0.000858, -0.002105, -0.0319, -0.00826, 0.01473, -0.007463, -0.00629, -0.00207))
