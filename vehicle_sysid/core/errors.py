"""Errors raised by the identification core.

Each subclasses a built-in so that callers who do not know this package can still
catch them sensibly; the command-line layer turns them into one ``ERROR: ...`` line.
"""

from __future__ import annotations

__all__ = ['SysidError', 'VehicleError', 'ModelError', 'DataError', 'SimulationDiverged']


class SysidError(Exception):
    """Base of every error raised on purpose by ``vehicle_sysid``."""


class VehicleError(SysidError, ValueError):
    """A vehicle description is incomplete, has unknown keys or bad values."""


class ModelError(SysidError, ValueError):
    """A model was asked for something it cannot do (unknown parameter, singular mass matrix)."""


class DataError(SysidError, ValueError):
    """A measured record cannot be used for identification."""


class SimulationDiverged(SysidError, ArithmeticError):
    """A simulation left the region where the model is meaningful.

    Attributes
    ----------
    time : float
        Time (s) at which the state left the admissible region.
    state_name : str
        Name of the first state found out of bounds (or non-finite).
    """

    def __init__(self, message: str, time: float, state_name: str) -> None:
        super().__init__(message)
        self.time = time
        self.state_name = state_name

    def __reduce__(self):
        # rebuilt with all three arguments when it crosses from a worker process
        return SimulationDiverged, (str(self), self.time, self.state_name)
