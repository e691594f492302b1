"""colcon installs the executables where `ros2 run vehicle_sysid <name>` looks for them."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_colcon_build_installs_runnable_executables_under_lib(tmp_path):
    colcon = shutil.which('colcon')
    if colcon is None:
        pytest.skip('colcon not installed')
    (tmp_path / 'src').mkdir()
    (tmp_path / 'src' / 'vehicle_sysid').symlink_to(ROOT)
    build = subprocess.run([colcon, '--log-base', 'log', 'build', '--base-paths', 'src/vehicle_sysid', '--packages-select', 'vehicle_sysid',
                            '--merge-install'], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    lib = tmp_path / 'install' / 'lib' / 'vehicle_sysid'
    assert {'simulator', 'autopilot', 'identifier', 'recorder'} <= {p.name for p in lib.iterdir()}
    assert (tmp_path / 'install' / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'vehicle_sysid').exists()
    assert (tmp_path / 'install' / 'share' / 'vehicle_sysid' / 'launch' / 'closed_loop.launch.py').exists()
    # what sourcing install/setup.bash does for Python, then run it as ros2 run would
    env = dict(os.environ, PYTHONPATH=f"{tmp_path / 'install' / 'lib' / 'python3.11' / 'site-packages'}:{os.environ.get('PYTHONPATH', '')}")
    run = subprocess.run([str(lib / 'identifier'), '--ros-args', '-p', 'window:=-1.0'], capture_output=True, text=True, env=env, timeout=60)
    assert run.returncode == 2
    assert run.stderr.strip() == 'ERROR: parameter window = -1.0 must be a positive number'  # one line, on stderr
