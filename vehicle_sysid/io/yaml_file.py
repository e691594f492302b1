"""Vehicle and parameter YAML files, read with a bounded safe loader.

:func:`load_yaml_text` is PyYAML's safe loader with four changes for files a user (or an
attacker) hands the tool: no anchors or aliases (a 500-byte "billion laughs" file
expands to gigabytes when printed; our files never need them), a size limit, duplicate
keys refused (YAML would keep the last silently), and numbers in scientific notation
without a dot (``1e-3``, YAML 1.1 reads them as strings) read as floats, as YAML 1.2
and every user expects.  Values quoted in error messages are shortened.
"""

from __future__ import annotations

import re
import reprlib
from pathlib import Path
from typing import Any

import yaml

from ..core.errors import VehicleError
from ..core.vehicle import Vehicle, vehicle_from_mapping
from .errors import ReaderError

__all__ = ['load_yaml_text', 'read_yaml_mapping', 'read_vehicle', 'read_coefficients', 'read_priors', 'MAX_YAML_BYTES', 'short']

#: Largest YAML file read (bytes): parameter files are a few hundred.
MAX_YAML_BYTES = 1_000_000
#: Largest integer accepted (about the largest float)
MAX_INTEGER = 10**308
_SHORT = reprlib.Repr()
_SHORT.maxstring, _SHORT.maxother, _SHORT.maxlist, _SHORT.maxdict, _SHORT.maxlevel = 60, 60, 6, 6, 2


def short(value: Any) -> str:
    """A repr of ``value`` bounded to about 60 characters (for error messages)."""
    return _SHORT.repr(value)


class _BoundedSafeLoader(yaml.SafeLoader):
    """SafeLoader without aliases or duplicate keys, reading 1e-3 as a float."""

    def compose_node(self, parent, index):  # noqa: ANN001 - PyYAML's signature
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.constructor.ConstructorError(None, None, f'YAML aliases (*{event.anchor}) are not accepted',
                                                    event.start_mark)
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):  # noqa: ANN001
        seen = set()
        for key_node, _ in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                continue  # a mapping or list as a key: the base class refuses it ("unhashable key")
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f'key {short(key)} given twice', key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node):  # noqa: ANN001
        # every number in our files is a float in the end: an integer beyond float range
        # (a 400-digit literal) would raise OverflowError wherever it is converted
        value = super().construct_yaml_int(node)
        if abs(value) > MAX_INTEGER:
            raise yaml.constructor.ConstructorError(None, None, f'integer of {len(str(abs(value)))} digits is out of range',
                                                    node.start_mark)
        return value


_BoundedSafeLoader.add_constructor('tag:yaml.org,2002:int', _BoundedSafeLoader.construct_yaml_int)

_BoundedSafeLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$'),
    list('-+0123456789'))


def load_yaml_text(text: str, source: str) -> Any:
    """Parse YAML ``text`` with the bounded safe loader; ``ReaderError`` naming ``source`` and the line."""
    if len(text) > MAX_YAML_BYTES:
        raise ReaderError(f'{source}: {len(text)} characters, more than the {MAX_YAML_BYTES} a parameter file may have')
    try:
        return yaml.load(text, Loader=_BoundedSafeLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as err:
        where = getattr(err, 'problem_mark', None)
        line = f' at line {where.line + 1}' if where is not None else ''
        problem = getattr(err, 'problem', None)
        why = f': {problem}' if problem and ('alias' in problem or 'twice' in problem or 'out of range' in problem) else ''
        raise ReaderError(f'{source}: not valid YAML{line}{why}') from err
    except RecursionError as err:
        raise ReaderError(f'{source}: YAML nested too deeply') from err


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
    data = load_yaml_text(text, str(path))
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
    """A YAML mapping NAME: value of coefficients; unknown names and non-numbers rejected.

    ``fit --json``'s output is accepted too (its ``coefficients`` mapping of
    ``NAME: {value, std, ...}``; the rest of the file is ignored): refit from the last result.
    """
    data = read_yaml_mapping(path)
    if isinstance(data.get('coefficients'), dict):
        data = data['coefficients']
    out: dict[str, float] = {}
    for key, value in data.items():
        if key not in known:
            msg = f'{path}: unknown coefficient {short(key)} (known: {", ".join(known)})'
            raise ReaderError(msg)
        if isinstance(value, dict) and 'value' in value:
            value = value['value']
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            msg = f'{path}: coefficient {key!r} must be a number, got {short(value)}'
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
            msg = f'{path}: unknown coefficient {short(key)} (known: {", ".join(known)})'
            raise ReaderError(msg)
        if not isinstance(entry, dict) or set(entry) != {'value', 'std'}:
            msg = f'{path}: prior {key!r} must be a mapping with exactly value and std, got {short(entry)}'
            raise ReaderError(msg)
        numbers = []
        for field in ('value', 'std'):
            v = entry[field]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                msg = f'{path}: prior {key!r} {field} must be a finite number, got {short(v)}'
                raise ReaderError(msg)
            numbers.append(float(v))
        if numbers[1] <= 0:
            msg = f'{path}: prior {key!r} std must be positive, got {numbers[1]!r}'
            raise ReaderError(msg)
        out[str(key)] = (numbers[0], numbers[1])
    return out
