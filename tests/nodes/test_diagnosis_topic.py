"""The identifier diagnoses each window of a replayed bag and publishes a Diagnosis."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np

from vehicle_sysid.core.autopilot import DepthAutopilot, simulate_closed_loop
from vehicle_sysid.core.effects import make_effect
from vehicle_sysid.core.excitation import make_excitation
from vehicle_sysid.core.model import PitchPlaneModel
from vehicle_sysid.io.bag import product_typestore, write_bag

DELAY_S = 0.15


def _bag_with_an_undeclared_delay(path):
    base = PitchPlaneModel()
    truth = PitchPlaneModel(effects=[make_effect('actuator_delay')])
    run = simulate_closed_loop(truth, truth.parameter_vector(delay=DELAY_S), DepthAutopilot(base, base.parameter_vector()), 10.0,
                               excitation=make_excitation('prbs', 0.03, 0.5, 0.5, seed=2), noise_std=(5e-4, 5e-3), seed=2,
                               depth_change_at=0.5)
    store = product_typestore()
    header, stamp = store.types['std_msgs/msg/Header'], store.types['builtin_interfaces/msg/Time']
    elevator, pitch_depth = store.types['vehicle_sysid_msgs/msg/ElevatorCommand'], store.types['vehicle_sysid_msgs/msg/PitchDepth']
    messages = []
    for t, u, p, d in zip(run.record.time, run.record.elevator, run.record.pitch, run.record.depth):
        ns = int(round(t * 1e9))
        h = header(stamp=stamp(sec=ns // 10**9, nanosec=ns % 10**9), frame_id='')
        messages.append(('/elevator_applied', 'vehicle_sysid_msgs/msg/ElevatorCommand', ns, elevator(header=h, angle=float(u))))
        messages.append(('/pitch_depth', 'vehicle_sysid_msgs/msg/PitchDepth', ns,
                         pitch_depth(header=h, pitch=float(p), depth=float(d), pitch_rate=float('nan'))))
    return write_bag(path, messages)


def test_replayed_window_with_an_undeclared_delay_is_diagnosed_on_the_topic(nodes, tmp_path):
    bag = _bag_with_an_undeclared_delay(tmp_path / 'bag')
    echo = subprocess.Popen([sys.executable, '-m', 'vehicle_sysid.cli', 'echo', '/diagnosis', '--count', '1', '--wait', '60', '--timeout', '240'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ident = nodes.start('identifier', bag=str(bag), init="'true'", window=10.0, step=10.0, diagnose=True,
                        diagnosis_candidates='[actuator_delay,actuator_lag,elevator_bias,pitch_sensor_bias]')
    out, err = echo.communicate(timeout=300)
    assert echo.returncode == 0, err + nodes.log(ident)[-3000:]
    assert re.search(r'^verdict: explained$', out, re.M), out
    assert re.search(r'^effects:\n- actuator_delay$', out, re.M), out
    value = float(re.search(r'^parameter_values:\n- (\S+)$', out, re.M).group(1))
    std = float(re.search(r'^parameter_standard_errors:\n- (\S+)$', out, re.M).group(1))
    assert abs(value - DELAY_S) <= 3 * std, (value, std)
    before = float(re.search(r'^cost_before: (\S+)$', out, re.M).group(1))
    after = float(re.search(r'^cost_after: (\S+)$', out, re.M).group(1))
    assert after < before / 2
    assert np.isfinite(float(re.search(r'^whiteness_p_pitch_after: (\S+)$', out, re.M).group(1)))


def test_an_unknown_candidate_effect_is_refused_with_one_line(nodes):
    proc = nodes.start('identifier', diagnose=True, diagnosis_candidates='[actuator_delay,waves]')
    assert proc.wait(30) == 2
    lines = [line for line in nodes.log(proc).splitlines() if line.startswith('ERROR')]
    assert len(lines) == 1 and "unknown effect 'waves'; the library has quadratic_drag" in lines[0], lines
