"""Residual tracing.  What is asserted here works; what does not yet is in the issue notes."""

import numpy as np
import pytest

from vehicle_sysid.core.autopilot import simulate_closed_loop
from vehicle_sysid.core.coefficients import SEED_TRUE
from vehicle_sysid.core.diagnosis import diagnose
from vehicle_sysid.core.excitation import make_excitation
from vehicle_sysid.core.record import split_record

NOISE = (5e-4, 5e-3)
WEIGHTS = {'weights': (1 / NOISE[0] ** 2, 1 / NOISE[1] ** 2)}


def _log(model, p, autopilot, seed, duration=30.0):
    return simulate_closed_loop(model, p, autopilot, duration, excitation=make_excitation('prbs', 0.03, 0.5, 1.0, seed=seed),
                                noise_std=NOISE, seed=seed).record


def test_clean_data_are_adequate_in_seeded_runs(model, p_true, autopilot):
    verdicts = [diagnose(_log(model, p_true, autopilot, seed), initial=dict(SEED_TRUE), estimator_options=WEIGHTS).verdict
                for seed in range(4)]
    false_alarms = sum(v != 'adequate' for v in verdicts)
    # whiteness at 5 % on two outputs (alpha/2 each): about 5 % false alarms expected
    assert false_alarms <= 1, verdicts


def test_adequate_adds_nothing_and_reports_before_equal_after(model, p_true, autopilot):
    d = diagnose(_log(model, p_true, autopilot, 1), initial=dict(SEED_TRUE), estimator_options=WEIGHTS)
    assert d.verdict == 'adequate' and d.effects == [] and d.effect is None
    assert d.after.cost == d.before.cost
    assert d.before.rms['pitch'] == pytest.approx(NOISE[0], rel=0.2)
    assert d.before.rms['depth'] == pytest.approx(NOISE[1], rel=0.2)


def test_segments_cover_every_row_once(table1_exact):
    parts = split_record(table1_exact, 1.0)
    assert len(parts) == 5
    assert sum(len(p) for p in parts) == len(table1_exact)
    np.testing.assert_array_equal(np.concatenate([p.time for p in parts]), table1_exact.time)

