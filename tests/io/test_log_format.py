"""Logs as loggers write them, read through a format file."""

import math
from pathlib import Path

import numpy as np
import pytest

from vehicle_sysid.core.coefficients import COEFFICIENT_NAMES, INERTIA_NAMES, SEED_TRUE
from vehicle_sysid.core.estimation import OutputErrorEstimator
from vehicle_sysid.core.vehicle import SEED_TORPEDO
from vehicle_sysid.io.csv_log import read_csv_log
from vehicle_sysid.io.errors import ReaderError
from vehicle_sysid.io.log_format import read_formatted_log, read_log_format, speed_note, submerged_spans
from vehicle_sysid.testing import Scenario, make_log

FORMATS = Path(__file__).resolve().parents[2] / 'config' / 'formats'
SIX = [n for n in COEFFICIENT_NAMES if n not in INERTIA_NAMES]


def _logger_text(log, rng: np.random.Generator, missing_every: int | None = 13) -> str:
    """35 whitespace-separated columns, no header, degrees, two fins, 999 = not available."""
    rec = log.record
    lines = []
    for k, (t, u, p, d) in enumerate(zip(rec.time, rec.elevator, rec.pitch, rec.depth)):
        cols = [f'{rng.normal():.3f}' for _ in range(35)]
        offset = 0.3 * rng.normal()  # the two fins disagree; their mean is the command
        cols[0] = repr(float(t))
        dropped = missing_every is not None and k % missing_every == 5
        cols[3] = '999' if not np.isfinite(d) or dropped else repr(float(d))
        cols[5] = '999' if not np.isfinite(p) else repr(math.degrees(p))
        cols[10] = repr(SEED_TORPEDO.speed)  # the speed it flew at
        cols[15], cols[16] = repr(math.degrees(u) + offset), repr(math.degrees(u) - offset)
        lines.append('  '.join(cols))
    return '\n'.join(lines) + '\n'


@pytest.fixture(scope='module')
def truth_log():
    return make_log(Scenario(duration=20.0, excitation='3-2-1-1', unit=0.5, seed=501, depth_change_at=1.0))


def _iver_format(tmp_path, **changes) -> Path:
    text = (FORMATS / 'iver2_like.yaml').read_text()
    text = text.replace('submerged: {depth: 0.5, min_duration: 5.0}\n', '').replace('resolution: {depth: 0.1}\n', '')
    for old, new in changes.items():
        text = text.replace(old, new)
    path = tmp_path / 'format.yaml'
    path.write_text(text)
    return path


def test_a_logger_layout_reads_as_the_same_record_as_the_csv(tmp_path, truth_log):
    log_path = tmp_path / 'logger.txt'
    log_path.write_text(_logger_text(truth_log, np.random.default_rng(0)))
    record = read_formatted_log(log_path, read_log_format(_iver_format(tmp_path)))
    rec = truth_log.record
    np.testing.assert_allclose(record.time, rec.time)
    np.testing.assert_allclose(record.elevator, rec.elevator, atol=1e-12)  # degrees back to radians, fins averaged
    np.testing.assert_allclose(record.pitch, rec.pitch, atol=1e-12, equal_nan=True)
    dropped = np.arange(len(rec.time)) % 13 == 5
    assert np.all(np.isnan(record.depth[dropped]))  # 999: not measured
    np.testing.assert_allclose(record.depth[~dropped], rec.depth[~dropped], atol=1e-12)
    assert np.all(record.speed == SEED_TORPEDO.speed)


def test_the_six_damping_and_control_terms_from_a_logger_log_equal_the_csvs(tmp_path, truth_log):
    log_path, csv_path = tmp_path / 'logger.txt', tmp_path / 'log.csv'
    log_path.write_text(_logger_text(truth_log, np.random.default_rng(1), missing_every=None))
    truth_log.to_csv(csv_path)
    estimator = OutputErrorEstimator(free=SIX, intervals='linearised')
    from_logger = estimator.fit(read_formatted_log(log_path, read_log_format(_iver_format(tmp_path))), dict(SEED_TRUE))
    from_csv = estimator.fit(read_csv_log(csv_path), dict(SEED_TRUE))
    assert from_logger.converged and from_csv.converged
    for name in SIX:
        assert from_logger.value(name) == pytest.approx(from_csv.value(name), rel=1e-6), name
        assert from_logger.value(name) == pytest.approx(SEED_TRUE[name], rel=0.10), name


def test_submerged_spans_leave_out_the_surface_time():
    from vehicle_sysid.core.record import Record

    t = np.arange(0, 100, 0.5)
    depth = np.where((t >= 20) & (t <= 70), 3.0, 0.1)
    depth[(t > 40) & (t < 41)] = 0.2  # a 1-s excursion to the surface
    depth[::7] = np.nan  # not every row measured
    rec = Record(t, np.zeros_like(t), np.zeros_like(t), depth)
    assert submerged_spans(rec, 0.5, 5.0) == [(20.0, 40.0), (41.0, 70.0)]
    assert submerged_spans(rec, 0.5, 25.0) == [(41.0, 70.0)]
    assert submerged_spans(rec, 5.0, 1.0) == []


def test_a_speed_unlike_the_models_is_named():
    assert speed_note(np.full(100, 14.6), 14.64) is None
    note = speed_note(np.linspace(0.1, 1.6, 100), 14.64)
    assert note.startswith("the logged forward speed is 0.175-1.5") and note.endswith('the fit integrates Gamma(t) = U(t) / l')


@pytest.mark.parametrize(('text', 'message'), [
    ('columns: {time: 1, elevator: 2, pitch: 3}\n', r'columns: depth not given'),
    ('header: false\ncolumns: {time: 1, elevator: 2, pitch: pitch, depth: 4}\n', r"columns: pitch is named 'pitch' but the log has no header"),
    ('columns: {time: 0, elevator: 2, pitch: 3, depth: 4}\n', r'columns: time index must be >= 1 \(1-based\), got 0'),
    ('columns: {time: 1, elevator: 2, pitch: 3, depth: 4}\nunits: {pitch: grad}\n', r'unit of pitch must be one of rad, deg, got'),
    ('columns: {time: 1, elevator: 2, pitch: 3, depth: 4}\nsign: {depth: 2}\n', r'sign of depth must be 1 or -1, got 2'),
    ('columns: {time: 1, elevator: 2, pitch: 3, depth: 4}\ndelimiter: "|"\n', r"delimiter must be one of ',', ';', 'tab', 'whitespace'"),
    # found by the coverage-guided fuzzing test (eighteenth session): a mapping or list
    # where a name is asked for was a TypeError (unhashable), not one line
    ('columns: {time: 1, elevator: 2, pitch: 3, depth: 4}\ndelimiter:\n  min_duration: 5.0\n',
     r"delimiter must be one of ',', ';', 'tab', 'whitespace', got \{"),
    ('columns: {time: 1, elevator: 2, pitch: 3, depth: 4}\nunits: {pitch: [deg]}\n', r'unit of pitch must be one of rad, deg, got \['),
    # keys of mixed types could not be sorted for the message (TypeError; fuzzing, eighteenth session)
    ('columns: {time: 1, elevator: 2, pitch: 3, depth: 4}\nsubmerged: {depth: 1, 0.5: 2}\n',
     r"submerged needs exactly depth \(m\) and min_duration \(s\), got \[0.5, 'depth'\]"),
    ('columns: {time: 1, elevator: 2, pitch: 3, depth: 4}\nrows: 3\n', r"unknown key 'rows'"),
    ('columns: {time: 1, elevator: 2, pitch: 3, depth: 4, heading: 5}\n', r"columns: unknown quantity 'heading'"),
    ('columns: {time: 1, elevator: 2, pitch: 3, depth: 4}\nsubmerged: {depth: 1}\n', r'submerged needs exactly depth \(m\) and min_duration'),
])
def test_a_bad_format_file_is_one_line_naming_the_key(tmp_path, text, message):
    path = tmp_path / 'f.yaml'
    path.write_text(text)
    with pytest.raises(ReaderError, match=message):
        read_log_format(path)


@pytest.mark.parametrize(('log', 'message'), [
    ('1 2 3\n2 3 4\n', r'line 1 has 3 fields; column 4 \(depth\) is beyond it \(wrong delimiter\?\)'),
    ('0 0 0 0\n0.1 0 abc 0\n', r"line 2, column 3 \(pitch\): not a number: 'abc'"),
    ('0,0,0,0\n0.1,0,0,0\n', r'line 1 has 1 fields; column 2 \(elevator\) is beyond it'),
])
def test_a_log_that_does_not_match_its_format_names_the_line_and_column(tmp_path, log, message):
    fmt = tmp_path / 'f.yaml'
    fmt.write_text('delimiter: whitespace\nheader: false\ncolumns: {time: 1, elevator: 2, pitch: 3, depth: 4}\n')
    path = tmp_path / 'log.txt'
    path.write_text(log)
    with pytest.raises(ReaderError, match=message):
        read_formatted_log(path, read_log_format(fmt))


def test_rows_without_time_or_elevator_are_left_out_and_counted(tmp_path):
    fmt = tmp_path / 'f.yaml'
    fmt.write_text('header: true\ncolumns: {time: t, elevator: [a, b], pitch: p, depth: d}\nmissing: [999]\n')
    path = tmp_path / 'log.csv'
    path.write_text('t,a,b,p,d\n0,0.01,0.03,0,1\n0.1,999,0.02,0,1\n0.2,999,999,0,1\n999,0,0,0,1\n0.3,0,0,0,1\n')
    record = read_formatted_log(path, read_log_format(fmt))
    assert record.speed is None
    np.testing.assert_allclose(record.time, [0, 0.1, 0.3])
    np.testing.assert_allclose(record.elevator, [0.02, 0.02, 0.0])
    assert set(record.notes) == {'1 row(s) without a time left out', '1 row(s) without a elevator left out',
                                 '1 row(s) with some elevator columns missing: the others averaged'}


def test_the_shipped_format_files_read(tmp_path):
    for path in sorted(FORMATS.glob('*.yaml')):
        fmt = read_log_format(path)
        assert set(fmt.columns) >= {'time', 'elevator', 'pitch', 'depth'}, path
    assert read_log_format(FORMATS / 'iver2_like.yaml').resolution == {'depth': 0.1}
