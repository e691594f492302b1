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


def test_yaml_aliases_are_refused_before_anything_expands(tmp_path):
    bomb = 'a: &a ["x","x","x","x","x","x","x","x","x"]\n' + ''.join(
        f'{chr(98 + k)}: &{chr(98 + k)} [*{chr(97 + k)},*{chr(97 + k)},*{chr(97 + k)},*{chr(97 + k)},*{chr(97 + k)},*{chr(97 + k)}]\n'
        for k in range(8)) + 'm: *i\n'
    path = tmp_path / 'bomb.yaml'
    path.write_text(bomb)
    with pytest.raises(ReaderError, match=r'bomb.yaml: not valid YAML at line 2: YAML aliases \(\*a\) are not accepted$'):
        read_vehicle(path)


def test_scientific_notation_without_a_dot_is_a_number(tmp_path):
    path = tmp_path / 'coefficients.yaml'
    path.write_text('Z_w: -3e-2\nM_de: -2.2E-3\nZ_de: 6e+0\n')
    assert read_coefficients(path, ('Z_w', 'M_de', 'Z_de')) == {'Z_w': -0.03, 'M_de': -0.0022, 'Z_de': 6.0}


def test_a_key_given_twice_is_refused_not_silently_overwritten(tmp_path):
    path = tmp_path / 'coefficients.yaml'
    path.write_text('Z_w: -0.03\nZ_w: -0.05\n')
    with pytest.raises(ReaderError, match=r"not valid YAML at line 2: key 'Z_w' given twice"):
        read_coefficients(path, ('Z_w',))


def test_huge_values_are_quoted_short_and_huge_integers_are_not_numbers(tmp_path):
    path = tmp_path / 'vehicle.yaml'
    path.write_text('m: 0.01489\nIy: 0.00104\nxg: -0.02\nzg: 0.002\nW: 0.04\nB: 0.04\nGamma: 4.1\nlength: ' + '9' * 400 + '\n')
    with pytest.raises(ReaderError, match=r'vehicle.yaml: not valid YAML at line 8: integer of 400 digits is out of range$') as info:
        read_vehicle(path)
    assert len(str(info.value)) < 200
    path.write_text('Z_w: "' + 'x' * 100_000 + '"\n')
    with pytest.raises(ReaderError, match='must be a number') as info:
        read_coefficients(path, ('Z_w',))
    assert len(str(info.value)) < 200


def test_an_integer_beyond_float_range_is_named_not_an_overflow(tmp_path):
    from vehicle_sysid.io.yaml_file import read_coefficients

    path = tmp_path / 'init.yaml'
    path.write_text('Z_w: ' + '9' * 400 + '\n')
    with pytest.raises(ReaderError, match=r'init.yaml: not valid YAML at line 1: integer of 400 digits is out of range$'):
        read_coefficients(path, ('Z_w',))
