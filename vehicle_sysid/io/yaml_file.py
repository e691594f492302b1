"""Vehicle and parameter YAML files, read with the safe loader."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from ..core.errors import VehicleError
from ..core.vehicle import Vehicle, vehicle_from_mapping
from .errors import ReaderError

__all__ = ['read_yaml_mapping', 'read_vehicle', 'read_coefficients']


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
