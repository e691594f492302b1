"""Vehicle and parameter YAML files, read with the safe loader."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from ..core.errors import VehicleError
from ..core.vehicle import Vehicle, vehicle_from_mapping
from .errors import ReaderError

__all__ = ['read_yaml_mapping', 'read_vehicle', 'read_coefficients', 'read_priors']


def read_yaml_mapping(path: str | Path) -> dict[str, Any]:
    """A YAML file whose top level is a mapping; ``ReaderError`` naming the file otherwise."""
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError as err:
        msg = f'{path}: no such file'
        raise ReaderError(msg) from err
    except (OSError, UnicodeDecodeError) as err:
        msg = f'{path}: cannot read ({err})'
        raise ReaderError(msg) from err
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        where = getattr(err, 'problem_mark', None)
        line = f' at line {where.line + 1}' if where is not None else ''
        msg = f'{path}: not valid YAML{line}'
        raise ReaderError(msg) from err
    except RecursionError as err:
        msg = f'{path}: YAML nested too deeply'
        raise ReaderError(msg) from err
    if not isinstance(data, dict):
        msg = f'{path}: expected a mapping of keys at the top level, got {type(data).__name__}'
        raise ReaderError(msg)
    return data


def read_vehicle(path: str | Path) -> Vehicle:
    """Vehicle YAML: dimensional SI or nondimensional keys (see :mod:`vehicle_sysid.core.vehicle`)."""
    data = read_yaml_mapping(path)
    # accept a ROS-style params file wrapping the keys under 'vehicle:'
    if set(data) == {'vehicle'} and isinstance(data['vehicle'], dict):
        data = data['vehicle']
    try:
        return vehicle_from_mapping(data, str(path))
    except VehicleError as err:
        raise ReaderError(str(err)) from err


def read_coefficients(path: str | Path, known: tuple[str, ...]) -> dict[str, float]:
    """A YAML mapping NAME: value of coefficients; unknown names and non-numbers rejected."""
    data = read_yaml_mapping(path)
    if set(data) == {'coefficients'} and isinstance(data['coefficients'], dict):
        data = data['coefficients']
    out: dict[str, float] = {}
    for key, value in data.items():
        if key not in known:
            msg = f'{path}: unknown coefficient {key!r} (known: {", ".join(known)})'
            raise ReaderError(msg)
        if isinstance(value, dict) and 'value' in value:
            value = value['value']
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            msg = f'{path}: coefficient {key!r} must be a number, got {value!r}'
            raise ReaderError(msg)
        out[str(key)] = float(value)
    return out


def read_priors(path: str | Path, known: tuple[str, ...]) -> dict[str, tuple[float, float]]:
    """A YAML mapping ``NAME: {value: v, std: s}`` of Gaussian priors on coefficients.

    Every entry needs a finite ``value`` and a positive finite ``std``; unknown names,
    missing keys and non-numbers are refused naming the key.
    """
    import math

    data = read_yaml_mapping(path)
    if set(data) == {'priors'} and isinstance(data['priors'], dict):
        data = data['priors']
    out: dict[str, tuple[float, float]] = {}
    for key, entry in data.items():
        if key not in known:
            msg = f'{path}: unknown coefficient {key!r} (known: {", ".join(known)})'
            raise ReaderError(msg)
        if not isinstance(entry, dict) or set(entry) != {'value', 'std'}:
            msg = f'{path}: prior {key!r} must be a mapping with exactly value and std, got {entry!r}'
            raise ReaderError(msg)
        numbers = []
        for field in ('value', 'std'):
            v = entry[field]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                msg = f'{path}: prior {key!r} {field} must be a finite number, got {v!r}'
                raise ReaderError(msg)
            numbers.append(float(v))
        if numbers[1] <= 0:
            msg = f'{path}: prior {key!r} std must be positive, got {numbers[1]!r}'
            raise ReaderError(msg)
        out[str(key)] = (numbers[0], numbers[1])
    return out
