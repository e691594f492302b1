"""vehicle-sysid batch as a user runs it: Dask workers, the output directory, resume, a separate scheduler."""

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vehicle_sysid.core.coefficients import SEED_TRUE
from vehicle_sysid.testing import Scenario, make_log

SIX = 'Z_w,Z_q,M_w,M_q,Z_de,M_de'


def run(*args, timeout=300):
    return subprocess.run([sys.executable, '-m', 'vehicle_sysid.cli', *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope='module')
def logs(tmp_path_factory):
    """Five 10-s truth logs, a copy of the first under another name, and a broken one."""
    folder = tmp_path_factory.mktemp('batch') / 'logs'
    folder.mkdir()
    for seed in range(5):
        make_log(Scenario(duration=10.0, excitation='3-2-1-1', seed=700 + seed, depth_change_at=1.0)).to_csv(folder / f'log{seed}.csv')
    (folder / 'copy.csv').write_bytes((folder / 'log0.csv').read_bytes())
    (folder / 'broken.csv').write_text('time,elevator\n0,0\n')
    return folder


def _rows(path: Path) -> list[dict]:
    with path.open() as handle:
        return list(csv.DictReader(handle))


def test_a_batch_writes_one_row_per_log_and_a_failing_log_is_a_row(logs, tmp_path):
    out = tmp_path / 'out'
    proc = run('batch', str(logs), '--out', str(out), '--workers', '2', '--init', 'true', '--free', SIX)
    assert proc.returncode == 3, proc.stderr  # finished, one log in error
    assert 'Traceback' not in proc.stderr
    first = _rows(out / 'results.csv')
    rows = {Path(r['log']).name: r for r in first}
    assert sorted(rows) == ['broken.csv', 'copy.csv', 'log1.csv', 'log2.csv', 'log3.csv', 'log4.csv']  # log0 = copy
    assert 'warning: ' in proc.stderr and 'has the same content as' in proc.stderr
    assert rows['broken.csv']['status'] == 'error'
    assert rows['broken.csv']['error'].endswith('broken.csv: missing column(s) pitch, depth (header has time, elevator)')
    for name in ('log1.csv', 'log2.csv', 'log3.csv', 'log4.csv'):
        row = rows[name]
        assert row['status'] == 'ok' and row['converged'] == 'True'
        for coefficient in SIX.split(','):
            assert abs(float(row[coefficient]) - SEED_TRUE[coefficient]) <= 4 * float(row[f'{coefficient}_std']), (name, coefficient)
        doc = json.loads((out / 'logs' / f'{row["key"]}.json').read_text())
        assert doc['coefficients']['M_de']['value'] == pytest.approx(float(row['M_de']), rel=1e-12)
    import pyarrow.parquet as pq

    table = pq.read_table(out / 'results.parquet').to_pydict()
    assert [Path(p).name for p in table['log']] == [Path(r['log']).name for r in _rows(out / 'results.csv')]
    assert table['M_de'][1] == pytest.approx(float(_rows(out / 'results.csv')[1]['M_de']), rel=1e-12)
    assert (out / 'summary.png').stat().st_size > 30_000
    # again: every log already done, nothing refitted, the same table
    again = run('batch', str(logs), '--out', str(out), '--workers', '2', '--init', 'true', '--free', SIX, '-q')
    assert '(6 already done, 1 duplicates)' in again.stdout, again.stdout
    assert _rows(out / 'results.csv') == first
    summary = run('batch', '--summary', str(out))
    assert summary.returncode == 0 and 'status: error 1, ok 5' in summary.stdout


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def test_a_separate_scheduler_gives_the_same_results_as_the_embedded_cluster(logs, tmp_path):
    port = _free_port()
    dask = Path(sys.executable).parent / 'dask'
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[2]), os.environ.get('PYTHONPATH', '')]))
    scheduler = subprocess.Popen([str(dask), 'scheduler', '--host', '127.0.0.1', '--port', str(port), '--no-dashboard'],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True)
    worker = subprocess.Popen([str(dask), 'worker', f'tcp://127.0.0.1:{port}', '--nworkers', '1', '--nthreads', '1', '--no-dashboard'],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True)
    try:
        remote, local = tmp_path / 'remote', tmp_path / 'local'
        for _ in range(60):  # the scheduler takes a few seconds to listen
            proc = run('batch', str(logs / 'log*.csv'), '--out', str(remote), '--scheduler', f'tcp://127.0.0.1:{port}',
                       '--init', 'true', '--free', SIX, '-q')
            if 'does not answer' not in proc.stderr:
                break
            time.sleep(1.0)
        assert proc.returncode == 0, proc.stderr
        assert run('batch', str(logs / 'log*.csv'), '--out', str(local), '--workers', '1', '--init', 'true', '--free', SIX,
                   '-q').returncode == 0
        a, b = _rows(remote / 'results.csv'), _rows(local / 'results.csv')
        assert [r['log'] for r in a] == [r['log'] for r in b] and len(a) == 5
        for ra, rb in zip(a, b):
            for name in SIX.split(','):
                assert float(ra[name]) == pytest.approx(float(rb[name]), rel=1e-12, abs=0)
    finally:
        for proc in (worker, scheduler):
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(20)


def test_a_scheduler_that_does_not_answer_is_one_line_within_ten_seconds(logs, tmp_path):
    start = time.monotonic()
    proc = run('batch', str(logs / 'log1.csv'), '--out', str(tmp_path / 'o'), '--scheduler', f'tcp://127.0.0.1:{_free_port()}')
    assert time.monotonic() - start < 20
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('ERROR: scheduler tcp://127.0.0.1:') and 'does not answer within 10 s' in lines[0]


def test_a_killed_batch_resumes_and_loses_no_finished_log(tmp_path):
    folder = tmp_path / 'many'
    folder.mkdir()
    for seed in range(16):
        make_log(Scenario(duration=10.0, excitation='doublet', seed=800 + seed, depth_change_at=1.0)).to_csv(folder / f'm{seed:02d}.csv')
    out = tmp_path / 'out'
    args = [sys.executable, '-m', 'vehicle_sysid.cli', 'batch', str(folder), '--out', str(out), '--workers', '2', '--init', 'true',
            '--free', SIX, '-q']
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while len(list((out / 'logs').glob('*.json'))) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the batch and its workers, at once
    proc.wait(20)
    finished = {p.name for p in (out / 'logs').glob('*.json')}
    assert 3 <= len(finished) < 16
    for path in (out / 'logs').glob('*.json'):
        json.loads(path.read_text())  # whole files only (written to a temporary name, then renamed)
    resumed = run('batch', str(folder), '--out', str(out), '--workers', '2', '--init', 'true', '--free', SIX, '-q')
    assert resumed.returncode == 0, resumed.stderr
    assert f'({len(finished)} already done, 0 duplicates)' in resumed.stdout
    rows = _rows(out / 'results.csv')
    assert len(rows) == 16 and all(r['status'] == 'ok' for r in rows)


def test_diagnose_adds_the_verdict_and_effect_of_each_log(tmp_path):
    folder = tmp_path / 'logs'
    folder.mkdir()
    make_log(Scenario(duration=20.0, excitation='prbs', amplitude=0.03, seed=900, depth_change_at=1.0)).to_csv(folder / 'clean.csv')
    make_log(Scenario(duration=20.0, excitation='prbs', amplitude=0.03, seed=901, depth_change_at=1.0,
                      effects=[('actuator_delay', {'delay': 0.12})])).to_csv(folder / 'delay.csv')
    out = tmp_path / 'out'
    proc = run('batch', str(folder), '--out', str(out), '--workers', '2', '--init', 'true', '--free', SIX, '--diagnose', '-q')
    assert proc.returncode == 0, proc.stderr
    rows = {Path(r['log']).name: r for r in _rows(out / 'results.csv')}
    assert rows['clean.csv']['verdict'] == 'adequate' and rows['clean.csv']['effect'] == ''
    assert rows['delay.csv']['verdict'] == 'explained' and rows['delay.csv']['effect'] == 'actuator_delay'
    assert 'verdicts: adequate 1, explained 1' in proc.stdout
