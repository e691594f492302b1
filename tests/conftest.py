"""Shared fixtures: known dynamics simulated once per session."""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import numpy as np
import pytest

from vehicle_sysid.core import kernel
from vehicle_sysid.core.autopilot import DepthAutopilot, simulate_closed_loop
from vehicle_sysid.core.coefficients import SEED_TRUE
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.core.table1 import table1_record


@pytest.fixture(scope='session', autouse=True)
def compiled_kernel() -> str:
    """The compiled simulation for every test (compiled into numba's cache on a first run;
    tests/core/test_kernel.py compares it with the NumPy paths)."""
    return kernel.warm()


@pytest.fixture(scope='session')
def model() -> PitchPlaneModel:
    return PitchPlaneModel()


@pytest.fixture(scope='session')
def p_true(model: PitchPlaneModel) -> np.ndarray:
    return model.parameter_vector(SEED_TRUE)


@pytest.fixture(scope='session')
def table1_exact():
    """The Table 1 record without rounding (noise-free)."""
    return table1_record(decimals=None)


@pytest.fixture(scope='session')
def table1_rounded():
    """The Table 1 record as in the paper: four decimals."""
    return table1_record(decimals=4)


@pytest.fixture(scope='session')
def autopilot(model: PitchPlaneModel, p_true: np.ndarray) -> DepthAutopilot:
    return DepthAutopilot(model, p_true)


@pytest.fixture(scope='session')
def excited_run(model, p_true, autopilot):
    """A 10-s closed-loop run with a 3-2-1-1 excitation on the elevator, noise-free."""
    def excitation(t: float) -> float:
        # 3-2-1-1 with a 0.4-s unit, starting at 1 s
        k = (t - 1.0) / 0.4
        return 0.05 * (1 if 0 <= k < 3 else -1 if 3 <= k < 5 else 1 if 5 <= k < 6 else -1 if 6 <= k < 7 else 0)

    return simulate_closed_loop(model, p_true, autopilot, 10.0, excitation=excitation, name='excited')
