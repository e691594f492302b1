import numpy as np
import pytest

from vehicle_sysid.core.autopilot import DepthAutopilot, simulate_closed_loop
from vehicle_sysid.core.errors import ModelError
from vehicle_sysid.core.excitation import make_excitation
from vehicle_sysid.core.model import PitchPlaneModel


def _fly(truth_step: float | None) -> np.ndarray:
    model = PitchPlaneModel()
    p = model.parameter_vector()
    run = simulate_closed_loop(model, p, DepthAutopilot(model, p), 10.0, excitation=make_excitation('3-2-1-1'),
                               truth_step=truth_step)
    return run.states


def test_a_finer_truth_step_converges_to_the_flown_truth_at_fourth_order():
    reference = _fly(0.000625)
    # RK4's error falls 16-fold per halving: 0.005 s is 10^4 times closer than the control period's 0.05 s
    coarse = np.abs(_fly(None) - reference).max()
    fine = np.abs(_fly(0.005) - reference).max()
    assert coarse > 0
    assert fine < 1e-3 * coarse


@pytest.mark.parametrize('step', [0.0, -0.01, 0.06])
def test_a_truth_step_beyond_the_control_period_is_refused_by_name(step):
    model = PitchPlaneModel()
    p = model.parameter_vector()
    with pytest.raises(ModelError, match=r'truth_step must be positive and at most the control period 0.05 s, got'):
        simulate_closed_loop(model, p, DepthAutopilot(model, p), 1.0, truth_step=step)
