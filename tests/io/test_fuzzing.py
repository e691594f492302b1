"""Property-based tests (hypothesis) and a bounded coverage-guided run (atheris) of the readers.

Every malformed input must end in the product's own error naming the file; never another
exception, a hang, or a silently partial result.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vehicle_sysid.core.errors import SysidError
from vehicle_sysid.io.bag import open_log, read_bag_record
from vehicle_sysid.io.csv_log import read_csv_log
from vehicle_sysid.io.yaml_file import read_vehicle

FUZZ = Path(__file__).resolve().parents[2] / 'fuzz'
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

cells = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=6), st.just(''))
rows = st.lists(st.lists(cells, min_size=0, max_size=6), max_size=12)


@SETTINGS
@given(header=st.lists(st.sampled_from(['time', 'elevator', 'pitch', 'depth', 'x', '']), max_size=6), body=rows)
def test_csv_reader_gives_a_record_or_a_named_error(tmp_path, header, body):
    path = tmp_path / 'log.csv'
    path.write_text('\n'.join([','.join(header), *(','.join(r) for r in body)]))
    try:
        rec = read_csv_log(path)
    except SysidError as err:
        assert str(path) in str(err)
        return
    # accepted: every row that had a time is there, and what it holds is finite or missing
    assert len(rec) == sum(1 for r in body if any(c.strip() for c in r))


def _read_or_named_error(reader, path: Path) -> None:
    """The reader either succeeds or raises the product's error naming ``path``."""
    try:
        reader(path)
    except SysidError as err:
        assert str(path) in str(err)


@SETTINGS
@given(data=st.binary(max_size=400))
def test_csv_reader_on_arbitrary_bytes(tmp_path, data):
    (tmp_path / 'log.csv').write_bytes(data)
    _read_or_named_error(read_csv_log, tmp_path / 'log.csv')


@SETTINGS
@given(text=st.text(max_size=300))
def test_vehicle_yaml_on_arbitrary_text(tmp_path, text):
    (tmp_path / 'v.yaml').write_text(text)
    _read_or_named_error(read_vehicle, tmp_path / 'v.yaml')


@SETTINGS
@given(text=st.text(max_size=300))
def test_bag_metadata_on_arbitrary_text(tmp_path, text):
    bag = tmp_path / 'bag'
    bag.mkdir(exist_ok=True)
    (bag / 'metadata.yaml').write_text(text)
    _read_or_named_error(open_log, bag)


@SETTINGS
@given(data=st.binary(max_size=600))
def test_mcap_reader_on_arbitrary_bytes(tmp_path, data):
    path = tmp_path / 'f.mcap'
    path.write_bytes(b'\x89MCAP0\r\n' + data)
    with pytest.raises(SysidError):
        read_bag_record(path)


def test_crashers_found_by_the_fuzzer_stay_fixed():
    crashers = sorted((FUZZ / 'crashers').glob('*'))
    crashers = [c for c in crashers if c.is_file() and c.name != 'README.md']
    if not crashers:
        pytest.skip('no crasher recorded yet')
    proc = subprocess.run([sys.executable, str(FUZZ / 'fuzz_readers.py'), *map(str, crashers)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_coverage_guided_fuzzing_for_30_seconds_finds_nothing(tmp_path):
    corpus = tmp_path / 'corpus'
    shutil.copytree(FUZZ / 'corpus', corpus)
    proc = subprocess.run([sys.executable, str(FUZZ / 'fuzz_readers.py'), '-max_total_time=30', f'-artifact_prefix={tmp_path}/', str(corpus)],
                          capture_output=True, text=True, timeout=180)
    found = list(tmp_path.glob('crash-*')) + list(tmp_path.glob('timeout-*'))
    assert proc.returncode == 0 and not found, proc.stderr[-3000:]
    assert 'Done' in proc.stderr
