"""A second vehicle for tests: the NPS AUV II vertical plane (Healey & Lienard 1993).

Source of the numbers: A. J. Healey and D. Lienard, "Multivariable sliding mode
control for autonomous diving and steering of unmanned underwater vehicles", IEEE J.
Oceanic Eng. 18(3):327-339, 1993, as transcribed in T. I. Fossen's Marine Systems
Simulator, ``VESSELS/npsauv.m`` (github.com/cybergalactic/MSS; the 2024 version and
the 1994 original by T. Lauvdal carry the same coefficients).  The paper itself was
not available here; the values below are MSS's.

Dimensional data: length L = 5.3 m, weight W = buoyancy B = 53.4 kN, mass W/g with
g = 9.81 m/s^2 (5443 kg), I_yy = 13587 kg m^2, CG on the CB's vertical (x_G = 0) and
z_G = 0.061 m below it, sea water rho = 1025 kg/m^3 (MSS's current value; its 1994
version used 1000).  Speed U = 1.83 m/s (6 ft/s, the nominal speed this model is usually flown at; not
checked against the paper; MSS has no fixed speed, its surge follows the propeller).

The coefficients are SNAME prime-system ones (forces over (rho/2) L^2 U^2 etc.), which
Eq. (4) of the seed takes as they are (it carries the factor 1/2 itself).  The pitch-
plane subset, named as in the seed (MSS name in brackets):

===========  =========  ==========================================
seed name    value      MSS name / meaning
===========  =========  ==========================================
Z_wdot       -0.24      Zwdot
Z_qdot       -0.0068    Zqdot
M_wdot       -0.0068    Mwdot
M_qdot       -0.017     Mqdot
Z_w          -0.30      Zw   (Z = (rho/2) L^2 Zw u w)
Z_q          -0.14      Zq   (Z = (rho/2) L^3 Zq u q)
M_w          +0.10      Muw  (M = (rho/2) L^3 Muw u w)
M_q          -0.068     Muq  (M = (rho/2) L^4 Muq u q)
Z_de         -0.073     Zds  (stern plane, Z = (rho/2) L^2 u^2 Zds ds)
M_de         -0.041     Mds  (M = (rho/2) L^3 u^2 Mds ds)
===========  =========  ==========================================

Left out (not part of the seed's model): the propeller-dependent terms (Zqn, Zwn,
Zdsn, Mqn, Mwn, Mdsn, multiplied by a thrust ratio that is 0 at the design
propeller speed), the bow planes (Zdb2, Mdb2), the roll/yaw couplings and the
strip-theory cross-flow drag (add it as the truth's ``quadratic_drag`` if wanted).
The sign convention is the seed's: positive stern plane gives a negative (upward)
heave force and a nose-down moment, as the seed torpedo's Z_de, M_de < 0.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Mapping

from ..core.vehicle import Vehicle, vehicle_from_mapping

__all__ = ['NPS_AUV_II', 'NPS_AUV_II_COEFFICIENTS', 'NPS_AUV_II_DIMENSIONAL']

#: Dimensional data (SI) of the NPS AUV II model; see the module docstring.
NPS_AUV_II_DIMENSIONAL: Mapping[str, float] = MappingProxyType({
    'length': 5.3,  # m
    'speed': 1.83,  # m/s
    'rho': 1025.0,  # kg/m^3
    'gravity': 9.81,  # m/s^2
    'weight': 53400.0,  # N
    'buoyancy': 53400.0,  # N
    'inertia_yy': 13587.0,  # kg m^2
    'xg': 0.0,  # m
    'zg': 0.061,  # m, CG below CB
})


def _nps_vehicle(d: Mapping[str, float]) -> Vehicle:
    """The dimensional data through the package's own reader (mass from the weight and g)."""
    keys = {k: d[k] for k in ('length', 'speed', 'rho', 'inertia_yy', 'xg', 'zg', 'weight', 'buoyancy')}
    return vehicle_from_mapping({**keys, 'mass': d['weight'] / d['gravity'], 'name': 'NPS AUV II'}, 'NPS AUV II')


#: NPS AUV II as a seed-model :class:`Vehicle` (m~ = 0.03567, I~y = 0.003170, z~g = 0.01151,
#: W~ = B~ = 0.06603 s^-2, Gamma = 0.3453 s^-1).
NPS_AUV_II: Vehicle = _nps_vehicle(NPS_AUV_II_DIMENSIONAL)

#: Its 10 pitch-plane coefficients in the seed's names (prime system).
NPS_AUV_II_COEFFICIENTS: Mapping[str, float] = MappingProxyType({
    'Z_wdot': -2.4e-1,
    'Z_qdot': -6.8e-3,
    'M_wdot': -6.8e-3,
    'M_qdot': -1.7e-2,
    'Z_w': -3.0e-1,
    'Z_q': -1.4e-1,
    'M_w': 1.0e-1,
    'M_q': -6.8e-2,
    'Z_de': -7.3e-2,
    'M_de': -4.1e-2,
})
