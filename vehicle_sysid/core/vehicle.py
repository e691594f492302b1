"""Known (not identified) properties of the vehicle: mass, inertia, CG, weight, speed.

The equations of motion are written, as in the seed paper, in the nondimensional
form obtained by dividing the heave equation by rho l^4 and the pitch equation by
rho l^5.  A :class:`Vehicle` therefore stores the nondimensional values

========  ==================  =========
name      definition          unit
========  ==================  =========
m         mass / (rho l^3)    1
Iy        I_yy / (rho l^5)    1
xg        x_G / l             1 (CG aft of CB is negative)
zg        z_G / l             1 (CG below CB is positive)
W         weight / (rho l^4)  s^-2
B         buoyancy / (rho l^4) s^-2
Gamma     U / l               s^-1
length    l                   m
========  ==================  =========
"""

from __future__ import annotations

import math
import reprlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from .errors import VehicleError

__all__ = ['Vehicle', 'SEED_TORPEDO', 'vehicle_from_mapping', 'STANDARD_GRAVITY']

STANDARD_GRAVITY = 9.80665  # m/s^2

NONDIMENSIONAL_KEYS = ('m', 'Iy', 'xg', 'zg', 'W', 'B', 'Gamma', 'length')
DIMENSIONAL_KEYS = ('length', 'speed', 'rho', 'mass', 'inertia_yy', 'xg', 'zg', 'weight', 'buoyancy')
OPTIONAL_KEYS = ('name',)


@dataclass(frozen=True)
class Vehicle:
    """Nondimensional vehicle constants of the seed's Eq. (4); see the module docstring."""

    m: float
    Iy: float
    xg: float
    zg: float
    W: float
    B: float
    Gamma: float
    length: float
    name: str = 'vehicle'

    def __post_init__(self) -> None:
        for key in NONDIMENSIONAL_KEYS:
            value = getattr(self, key)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                msg = f'vehicle value {key!r} must be a finite number, got {reprlib.repr(value)}'
                raise VehicleError(msg)
        for key in ('m', 'Iy', 'Gamma', 'length'):
            if getattr(self, key) <= 0:
                msg = f'vehicle value {key!r} must be positive, got {getattr(self, key)!r}'
                raise VehicleError(msg)

    @property
    def speed(self) -> float:
        """Forward speed U (m/s)."""
        return self.Gamma * self.length


# The seed paper's "representative torpedo"; l follows from W/m = g/l (NOTES.md).
SEED_TORPEDO = Vehicle(
    m=0.01489,
    Iy=0.00104,
    xg=-0.02096,
    zg=0.00206,
    W=0.04089,
    B=0.03998,
    Gamma=4.1,
    length=STANDARD_GRAVITY * 0.01489 / 0.04089,
    name='seed torpedo',
)


def _finite(value: int | float) -> bool:
    """A finite float, also for an integer too large for one (a 400-digit YAML integer)."""
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def vehicle_from_mapping(values: Mapping[str, Any], source: str = 'vehicle') -> Vehicle:
    """Build a :class:`Vehicle` from dimensional SI or nondimensional keys.

    Parameters
    ----------
    values : mapping
        Either the nondimensional keys ``m, Iy, xg, zg, W, B, Gamma, length`` or the
        dimensional ones ``length (m), speed (m/s), rho (kg/m^3), mass (kg),
        inertia_yy (kg m^2), xg (m), zg (m), weight (N), buoyancy (N)``.
    source : str
        Name used in error messages (usually the file path).

    Raises
    ------
    VehicleError
        On unknown, missing or non-numeric keys.
    """
    if not isinstance(values, Mapping):
        msg = f'{source}: expected a mapping of vehicle keys, got {type(values).__name__}'
        raise VehicleError(msg)
    keys = set(values)
    dimensional = 'mass' in keys or 'rho' in keys or 'speed' in keys
    expected = DIMENSIONAL_KEYS if dimensional else NONDIMENSIONAL_KEYS
    unknown = sorted(str(k) for k in keys - set(expected) - set(OPTIONAL_KEYS))
    if unknown:
        kind = 'dimensional' if dimensional else 'nondimensional'
        msg = f'{source}: unknown vehicle key(s) {", ".join(unknown)} for a {kind} vehicle (expected {", ".join(expected)})'
        raise VehicleError(msg)
    missing = [k for k in expected if k not in keys]
    if missing:
        msg = f'{source}: missing vehicle key(s) {", ".join(missing)}'
        raise VehicleError(msg)
    numbers: dict[str, float] = {}
    for key in expected:
        value = values[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not _finite(value):
            msg = f'{source}: vehicle key {key!r} must be a finite number, got {reprlib.repr(value)}'
            raise VehicleError(msg)
        numbers[key] = float(value)
    name = str(values.get('name', Path(source).stem if source != 'vehicle' else 'vehicle'))
    if not dimensional:
        return Vehicle(name=name, **numbers)
    for key in ('length', 'speed', 'rho', 'mass', 'inertia_yy'):
        if numbers[key] <= 0:
            msg = f'{source}: vehicle key {key!r} must be positive, got {numbers[key]!r}'
            raise VehicleError(msg)
    length, rho = numbers['length'], numbers['rho']
    return Vehicle(
        m=numbers['mass'] / (rho * length**3),
        Iy=numbers['inertia_yy'] / (rho * length**5),
        xg=numbers['xg'] / length,
        zg=numbers['zg'] / length,
        W=numbers['weight'] / (rho * length**4),
        B=numbers['buoyancy'] / (rho * length**4),
        Gamma=numbers['speed'] / length,
        length=length,
        name=name,
    )

