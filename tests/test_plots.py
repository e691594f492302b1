"""The pictures a person looks at: what they must show."""

import numpy as np
from PIL import Image

from vehicle_sysid.plots import _estimate_limits, plot_running_estimate


def test_a_running_estimate_far_from_the_truth_stays_in_its_panel():
    # the main job's Z_qdot: truth -0.0011, the lag-bent estimate +0.005 (beyond +-150 % of the truth)
    lo, hi = _estimate_limits(-0.001132, np.array([0.002999, 0.001342, 0.005082]))
    assert lo <= -0.001132 * 2.5 and hi >= 0.005082
    # estimates near the truth keep the +-150 % view, padded by 5 %
    lo, hi = _estimate_limits(-0.0288, np.array([-0.03, -0.029, np.nan]))
    assert np.isclose(lo, -0.0288 * 2.5 - 0.05 * 0.0288 * 3) and np.isclose(hi, 0.0288 * 0.5 + 0.05 * 0.0288 * 3)


def test_the_running_estimate_picture_is_written(tmp_path):
    truth = {'Z_w': -0.0288, 'M_q': -0.006589}
    history = [{'time': t, 'coefficients': {n: {'value': v * (1 + 0.1 * k), 'std': abs(v) * 0.2} for n, v in truth.items()}}
               for k, t in enumerate((5.0, 10.0, 15.0))]
    path = tmp_path / 'running.png'
    plot_running_estimate(path, history, truth, 'test')
    with Image.open(path) as image:
        assert image.size[0] > 500 and image.size[1] > 500
