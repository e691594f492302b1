import numpy as np
import pytest

from vehicle_sysid.io.csv_log import read_csv_log, write_csv_log
from vehicle_sysid.io.errors import ReaderError


def _write(tmp_path, text, name='log.csv'):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_round_trip_keeps_missing_cells_missing(tmp_path, table1_rounded):
    path = tmp_path / 'log.csv'
    write_csv_log(path, table1_rounded)
    back = read_csv_log(path)
    np.testing.assert_array_equal(back.time, table1_rounded.time)
    np.testing.assert_array_equal(back.elevator, table1_rounded.elevator)
    np.testing.assert_array_equal(np.isnan(back.pitch), np.isnan(table1_rounded.pitch))
    np.testing.assert_allclose(back.depth[::4], table1_rounded.depth[::4])


def test_other_columns_are_ignored_and_order_is_free(tmp_path):
    rec = read_csv_log(_write(tmp_path, 'depth,note,time,pitch,elevator\n1.0,a,0,0.1,0.0\n,b,0.1,,0.01\n'))
    assert rec.depth[0] == 1.0 and np.isnan(rec.depth[1]) and rec.elevator[1] == 0.01


@pytest.mark.parametrize(('text', 'message'), [
    ('time,elevator,pitch\n0,0,0\n', r'missing column\(s\) depth'),
    ('time,elevator,pitch,depth\n0,0,abc,1\n', r"line 2: pitch is not a number: 'abc'"),
    ('time,elevator,pitch,depth\n0,0,nan,1\n', r"line 2: pitch is 'nan'; write an empty cell"),
    ('time,elevator,pitch,depth\n0,0,inf,1\n', r"line 2: pitch is 'inf'"),
    ('time,elevator,pitch,depth\n0,0,0,0\n0.2,0,0,0\n0.1,0,0,0\n', r'time is not strictly increasing at row 3'),
    ('time,elevator,pitch,depth\n0,,0,0\n', r'line 2: empty elevator cell'),
    ('time,elevator,pitch,depth\n', r'no data rows after the header'),
    ('', r'empty file'),
])
def test_bad_logs_get_one_clear_message(tmp_path, text, message):
    with pytest.raises(ReaderError, match=message):
        read_csv_log(_write(tmp_path, text))


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ReaderError, match=r'nope\.csv: no such file'):
        read_csv_log(tmp_path / 'nope.csv')


def test_binary_file_is_not_text(tmp_path):
    path = tmp_path / 'bin.csv'
    path.write_bytes(b'time,elevator,pitch,depth\n\xff\xfe\x00')
    with pytest.raises(ReaderError, match='not UTF-8 text'):
        read_csv_log(path)


def test_an_excel_utf8_csv_with_a_byte_order_mark_reads(tmp_path):
    path = tmp_path / 'excel.csv'
    path.write_bytes('\ufefftime,elevator,pitch,depth\n0,0.01,0.0,1.0\n0.05,0.01,0.0,1.0\n'.encode('utf-8'))
    assert len(read_csv_log(path)) == 2


def test_a_column_given_twice_is_refused_naming_both(tmp_path):
    path = tmp_path / 'twice.csv'
    path.write_text('time,elevator,pitch,depth,pitch\n0,0.01,0.0,1.0,0.5\n0.05,0.01,0.0,1.0,0.5\n')
    with pytest.raises(ReaderError, match=r'column\(s\) given twice: pitch \(columns 3, 5\); keep one'):
        read_csv_log(path)
