import pytest

from vehicle_sysid.core.vehicle import SEED_TORPEDO
from vehicle_sysid.io.errors import ReaderError
from vehicle_sysid.io.yaml_file import read_coefficients, read_vehicle

NONDIM = 'm: 0.01489\nIy: 0.00104\nxg: -0.02096\nzg: 0.00206\nW: 0.04089\nB: 0.03998\nGamma: 4.1\nlength: 3.5711\n'


def test_nondimensional_vehicle_file(tmp_path):
    path = tmp_path / 'v.yaml'
    path.write_text(NONDIM)
    v = read_vehicle(path)
    assert v.m == SEED_TORPEDO.m and v.length == 3.5711


@pytest.mark.parametrize(('text', 'message'), [
    (NONDIM + 'colour: red\n', r"unknown vehicle key\(s\) colour"),
    (NONDIM.replace('Gamma: 4.1\n', ''), r"missing vehicle key\(s\) Gamma"),
    (NONDIM.replace('4.1', 'fast'), r"'Gamma' must be a finite number"),
    ('- 1\n- 2\n', 'expected a mapping'),
    ('m: [1\n', 'not valid YAML at line'),
    ('!!python/object/apply:os.system ["true"]\n', 'not valid YAML'),
])
def test_bad_vehicle_files_are_named(tmp_path, text, message):
    path = tmp_path / 'v.yaml'
    path.write_text(text)
    with pytest.raises(ReaderError, match=message):
        read_vehicle(path)


def test_coefficient_file_rejects_unknown_names(tmp_path):
    path = tmp_path / 'c.yaml'
    path.write_text('Z_w: -0.03\nZ_x: 1\n')
    with pytest.raises(ReaderError, match="unknown coefficient 'Z_x'"):
        read_coefficients(path, ('Z_w',))
