"""Independent test and benchmark data: a truth that shares no code with the product's model.

:mod:`.truth` re-derives the seed's Eq. (4) and its effects and integrates them with a
fine fixed-step RK4 (0.005 s); :mod:`.logs` flies closed-loop scenarios on it and
returns CSV-like logs with the truth behind them; :mod:`.vehicles` adds a second
vehicle (NPS AUV II).  Nothing here imports ``core.model``, ``core.simulation`` or
``core.effects``.
"""

from .logs import EXCITATION_KINDS, DepthController, GeneratedLog, Scenario, excitation_signal, make_log, random_effect, random_scenario
from .truth import (
    DEFAULT_STEP,
    EFFECT_PARAMETERS,
    TruthEffects,
    TruthModel,
    TruthTrajectory,
    TruthTrim,
    ZohCommand,
    discrete_lqr,
    integrate,
    linearise,
    rhs,
    trim,
)
from .vehicles import NPS_AUV_II, NPS_AUV_II_COEFFICIENTS, NPS_AUV_II_DIMENSIONAL

__all__ = [
    'DEFAULT_STEP', 'EFFECT_PARAMETERS', 'EXCITATION_KINDS', 'NPS_AUV_II', 'NPS_AUV_II_COEFFICIENTS', 'NPS_AUV_II_DIMENSIONAL',
    'DepthController', 'GeneratedLog', 'Scenario', 'TruthEffects', 'TruthModel', 'TruthTrajectory', 'TruthTrim', 'ZohCommand',
    'discrete_lqr', 'excitation_signal', 'integrate', 'linearise', 'make_log', 'random_effect', 'random_scenario', 'rhs', 'trim',
]
