"""The command line, run as a user would: a separate process, stdout/stderr and exit codes."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from vehicle_sysid.io.csv_log import write_csv_log


def run(*args, cwd=None):
    return subprocess.run([sys.executable, '-m', 'vehicle_sysid.cli', *args], capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.fixture(scope='module')
def log_csv(tmp_path_factory, table1_rounded):
    path = tmp_path_factory.mktemp('cli') / 'table1.csv'
    write_csv_log(path, table1_rounded)
    return path


def test_fit_writes_the_documented_json_and_a_plot(log_csv, tmp_path):
    out, png = tmp_path / 'fit.json', tmp_path / 'fit.png'
    proc = run('fit', str(log_csv), '--weights', 'paper', '--json', str(out), '--plot', str(png))  # Table 1: the paper's weights
    assert proc.returncode == 0, proc.stderr
    assert 'iteration' in proc.stderr  # progress goes to stderr
    doc = json.loads(out.read_text())
    assert set(doc) >= {'coefficients', 'cost', 'cost_initial', 'iterations', 'converged', 'elapsed_s', 'fit_percent'}
    assert set(doc['coefficients']['M_q']) == {'value', 'std', 'interval', 'interval_method', 'relative_half_width'}
    bounded = 0
    for entry in doc['coefficients'].values():
        low, high = entry['interval']
        if entry['interval_method'] == 'none':  # not determined: unbounded, written as null
            assert low is None and high is None
        else:
            # a profile end the data do not reach is unbounded (null) too, but not both
            assert entry['interval_method'] in ('linearised', 'profile') and (low, high) != (None, None)
            assert (low is None or low < entry['value']) and (high is None or entry['value'] < high)
            bounded += 1
    assert bounded >= 2  # Table 1 bounds at least M_qdot and Z_de (from above)
    assert doc['level'] == 0.95 and doc['determination'].startswith(('these data determine', 'weakly', 'not at all'))
    assert 'determination:' in proc.stdout and '95 % interval' in proc.stdout
    assert doc['converged'] is True
    assert doc['fit_percent']['pitch'] > 99.0 and doc['fit_percent']['depth'] > 99.0
    assert png.stat().st_size > 20_000  # a real figure, not an empty canvas


def _readme_fit_example() -> tuple[list[str], list[str], list[str]]:
    """The README's example: (simulate arguments, fit arguments, the printed lines it shows)."""
    text = (Path(__file__).parents[1] / 'README.md').read_text()
    intro, block = text.split('then `vehicle-sysid fit run.csv', 1)
    simulate = intro.rsplit('`vehicle-sysid simulate run.csv', 1)[1].split('`', 1)[0].split()
    fit = block.split('`', 1)[0].split()
    lines = [line[4:] for line in block.split('\n\n', 2)[1].splitlines() if line.startswith('    ')]
    return simulate, fit, lines


def test_the_readmes_fit_example_is_what_the_commands_print(tmp_path):
    simulate, fit, shown = _readme_fit_example()
    assert len(shown) == 5 and fit[:2] == ['--init', 'true']
    log = tmp_path / 'run.csv'
    assert run('simulate', str(log), *simulate).returncode == 0
    proc = run('fit', str(log), *fit, '-q')
    assert proc.returncode == 0, proc.stderr
    printed = proc.stdout.splitlines()
    for line in shown:
        # the wall time in the cost line is the machine's
        pattern = re.escape(line).replace(re.escape(re.search(r'\(\d+\.\d+ s\)', line).group(0)), r'\(\d+\.\d+ s\)') \
            if line.startswith('cost ') else re.escape(line)
        assert any(re.fullmatch(pattern, p) for p in printed), f'README line not printed: {line}\n' + proc.stdout


def test_fit_with_fixed_coefficients(log_csv, tmp_path):
    out = tmp_path / 'fit.json'
    proc = run('fit', str(log_csv), '--init', 'true', '--free', 'Z_w,M_w,Z_de,M_de', '--json', str(out), '-q')
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc['coefficients']['Z_wdot']['std'] == 0.0
    assert doc['free'][:4] == ['Z_w', 'M_w', 'Z_de', 'M_de']


def test_reproduce_table1_prints_the_table(tmp_path):
    out = tmp_path / 't1.json'
    proc = run('reproduce', 'table1', '--json', str(out), '-q')
    assert proc.returncode == 0, proc.stderr
    assert 'Table 1 reproduction' in proc.stdout and 'M_wdot' in proc.stdout
    doc = json.loads(out.read_text())
    assert doc['lm']['cost'] <= doc['cost_true']
    assert doc['iterations_to_reach_cost_true']['lm'] <= 25


@pytest.mark.parametrize(('setup', 'args', 'message'), [
    (None, ['fit', 'missing.csv'], 'ERROR: missing.csv: no such file'),
    ('time,elevator,pitch\n0,0,0\n', ['fit', 'bad.csv'], r'ERROR: bad.csv: missing column(s) depth'),
    ('time,elevator,pitch,depth\n0,0,x,0\n', ['fit', 'bad.csv'], "ERROR: bad.csv: line 2: pitch is not a number: 'x'"),
    ('time,elevator,pitch,depth\n0,0,0,0\n0.1,0,0,0\n', ['fit', 'bad.csv'], 'ERROR: 4 measured values for 14 free parameters'),
    (None, ['fit', 'missing.csv', '--free', 'Z_x'], 'ERROR: missing.csv: no such file'),
    (None, ['diagnose', 'missing.csv', '--segment', '-5'], 'ERROR: --segment must be seconds > 0, or 0 for the whole log, got -5.0'),
    (None, ['diagnose', 'missing.csv', '--segment', 'nan'], 'ERROR: --segment must be seconds > 0, or 0 for the whole log, got nan'),
    (None, ['diagnose', 'missing.csv', '--workers', '300'], 'ERROR: --workers must be from 1 to 32, got 300'),
    (None, ['simulate', 'out.csv', '--sample-every', '0'], 'ERROR: --sample-every must be an integer >= 1'),
    (None, ['simulate', 'out.csv', '--decimals', '-3'], 'ERROR: --decimals must be >= 0, got -3'),
    (None, ['simulate', 'out.csv', '--pitch-noise', 'nan'], 'ERROR: --pitch-noise must be a finite standard deviation >= 0, got nan'),
    (None, ['simulate', 'out.csv', '--seed', '-1'], 'ERROR: --seed must be >= 0, got -1'),
    (None, ['simulate', 'out.csv', '--truth-step', '0.1'],
     'ERROR: --truth-step must be positive and at most the 20-Hz control period 0.05 s, got 0.1'),
    ('time,elevator,pitch,depth\n0,0,0,0\n0.1,1e200,0,0\n0.2,0,0,0\n', ['fit', 'bad.csv'],
     'ERROR: bad.csv: elevator 1e+200 rad at row 2 (t = 0.1 s) is beyond +-3.142 rad; angles must be in radians'),
    ('time,elevator,pitch,depth\n0,0,45,0\n0.1,0,45,0\n', ['fit', 'bad.csv'],
     'ERROR: bad.csv: pitch 45 rad at row 1 (t = 0 s) is beyond +-3.142 rad; angles must be in radians'),
    (None, ['fit', '/dev/zero'], 'ERROR: /dev/zero: is a character device, not a log file'),
    ('fifo', ['fit', 'bad.csv'], 'ERROR: bad.csv: is a FIFO, not a log file'),
    (None, ['fit', 'a' * 300 + '.csv'], 'ERROR: ' + 'a' * 120 + '... (304 characters): File name too long'),
    (None, ['fit', 'missing.csv', '--plot', 'x.xyz'], 'ERROR: --plot x.xyz: give a file name ending in one of .png, .pdf'),
    (None, ['fit', 'missing.csv', '--plot', 'out'], 'ERROR: --plot out: give a file name ending in one of .png'),
    (None, ['fit', 'missing.csv', '--json', 'nowhere/x.json'], 'ERROR: --json nowhere/x.json: directory nowhere does not exist'),
    (None, ['diagnose', 'missing.csv', '--plot', 'nowhere/d.png'], 'ERROR: --plot nowhere/d.png: directory nowhere does not exist'),
    (None, ['record', '', '--duration', '1'], 'ERROR: record: OUT must name a bag directory to create, got an empty string'),
    (None, ['closed-loop', '--real-time-factor', '0'], 'ERROR: --real-time-factor must be a positive number, got 0'),
    (None, ['closed-loop', '--duration', '0'], 'ERROR: --duration must be a positive number, got 0'),
    (None, ['closed-loop', '--window', '-1'], 'ERROR: --window must be a positive number, got -1'),
    (None, ['closed-loop', '--truth-step', '0'], 'ERROR: --truth-step must be a positive number, got 0'),
    (None, ['closed-loop', '--truth-step', '0.1'], 'ERROR: --truth-step must be at most the 20-Hz sample period 0.05 s, got 0.1'),
    (None, ['closed-loop', '--window', '40'], 'ERROR: --window 40 s is longer than --duration 30 s'),
    (None, ['closed-loop', '--out', '/proc/no/such'], 'ERROR: /proc/no: No such file or directory'),
    ('time,elevator,pitch,depth\n0,0,0,0\n0.1,0,0,0\n', ['fit', 'bad.csv', '--estimate-initial', 'chi0,q0,chi0'],
     'ERROR: --estimate-initial: chi0 given twice'),
    ('time,elevator,pitch,depth\n0,0,0,0\n0.1,0,0,0\n', ['diagnose', 'bad.csv', '--candidates', 'elevator_bias,elevator_bias'],
     'ERROR: --candidates: elevator_bias given twice'),
])
def test_bad_input_gets_one_error_line_and_no_traceback(tmp_path, setup, args, message):
    if setup == 'fifo':
        os.mkfifo(tmp_path / 'bad.csv')  # opened without a writer it would block forever
    elif setup is not None:
        (tmp_path / 'bad.csv').write_text(setup)
    proc = run(*args, cwd=tmp_path)
    assert proc.returncode == 1
    assert 'Traceback' not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), proc.stderr


def test_unknown_free_name_and_bad_vehicle(tmp_path, log_csv):
    proc = run('fit', str(log_csv), '--free', 'Z_x', '-q')
    assert proc.returncode == 1 and 'ERROR: --free: unknown name(s) Z_x' in proc.stderr
    (tmp_path / 'v.yaml').write_text('m: 1\n')
    proc = run('fit', str(log_csv), '--vehicle', str(tmp_path / 'v.yaml'), '-q')
    assert proc.returncode == 1 and 'missing vehicle key(s) Iy' in proc.stderr and 'Traceback' not in proc.stderr


def test_divergent_initial_guess_is_one_line(tmp_path, log_csv):
    (tmp_path / 'init.yaml').write_text('M_w: 0.2\n')
    proc = run('fit', str(log_csv), '--init', str(tmp_path / 'init.yaml'), '-q')
    assert proc.returncode == 1
    assert proc.stderr.startswith('ERROR: the simulation from the initial parameter set diverges (simulation diverged at t = ')
    assert 'Traceback' not in proc.stderr


def test_fit_accepts_a_bag_with_topic_options(tmp_path, table1_rounded):
    from tests.io.test_bag import _vehicle_messages
    from vehicle_sysid.io.bag import write_bag

    bag = write_bag(tmp_path / 'bag', _vehicle_messages(table1_rounded))
    out = tmp_path / 'fit.json'
    proc = run('fit', str(bag), '--elevator-topic', '/elevator_applied', '--pitch-topic', '/pitch_depth', '--weights', 'paper',
               '--json', str(out), '-q')
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc['converged'] and doc['fit_percent']['depth'] > 99.0
    proc = run('fit', str(bag), '--elevator-topic', '/nope', '-q')
    assert proc.returncode == 1 and proc.stderr.startswith('ERROR: ') and 'no topic /nope; topics are' in proc.stderr


def test_diagnose_writes_the_documented_json_and_plot(tmp_path):
    from vehicle_sysid.testing import Scenario, make_log

    # a clean 20-s log flown on the independent truth (seed 401 of tests/core/test_diagnosis.py's range)
    log = tmp_path / 'log.csv'
    make_log(Scenario(duration=20.0, excitation='prbs', amplitude=0.03, depth_change_at=1.0, seed=401)).to_csv(log)
    out, png = tmp_path / 'd.json', tmp_path / 'd.png'
    proc = run('diagnose', str(log), '--init', 'true', '--json', str(out), '--plot', str(png))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith('verdict: adequate') and 'whiteness p pitch' in proc.stdout
    doc = json.loads(out.read_text())
    assert set(doc) >= {'verdict', 'effect', 'effects', 'cost_before', 'cost_after', 'candidates', 'coefficients_base', 'coefficients'}
    assert doc['verdict'] == 'adequate' and doc['effect'] is None and doc['effects'] == []
    assert doc['cost_after'] == doc['cost_before']
    # the noise the fits were weighted by, estimated (the scenario's: 5e-4 rad, 5e-3 m)
    assert 'weighted as noise of pitch' in proc.stdout
    for output, true_sigma in (('pitch', 5e-4), ('depth', 5e-3)):
        assert 0.85 < doc['noise_sigma'][output] / true_sigma < 1.15, doc['noise_sigma']
    # the periodic disturbance's search counted as at least T / (2 dt) tries: 20 s at 20 Hz, 5-s segments
    assert doc['frequency_trials'] >= 20.0 / (2 * 0.05)
    assert png.stat().st_size > 20_000


def test_diagnose_help_states_the_level_the_diagnosis_defaults_to():
    from vehicle_sysid.core.diagnosis import DEFAULT_ALPHA

    proc = run('diagnose', '--help')
    assert proc.returncode == 0 and f'whiteness and significance level (default {DEFAULT_ALPHA:g})' in ' '.join(proc.stdout.split())


def test_a_fit_stopped_by_the_iteration_cap_exits_3_and_still_writes_its_result(log_csv, tmp_path):
    out = tmp_path / 'capped.json'
    proc = run('fit', str(log_csv), '--weights', 'paper', '--max-iterations', '2', '--continuation', 'off', '--segments', 'off',
              '--json', str(out), '-q')
    assert proc.returncode == 3, proc.stderr
    doc = json.loads(out.read_text())
    assert doc['converged'] is False and doc['iterations'] == 2 and doc['message'] == 'maximum of 2 iterations reached'
    assert any('intervals are centred on an unconverged point' in w for w in doc['warnings'])
    assert 'Traceback' not in proc.stderr


def test_diagnose_names_an_undeclared_fin_offset_with_two_workers(tmp_path, autopilot):
    from vehicle_sysid.core.autopilot import simulate_closed_loop
    from vehicle_sysid.core.effects import EFFECT_LIBRARY, make_effect
    from vehicle_sysid.core.excitation import make_excitation
    from vehicle_sysid.core.model import PitchPlaneModel

    truth = PitchPlaneModel(effects=[make_effect('elevator_bias')])
    rec = simulate_closed_loop(truth, truth.parameter_vector(elevator_bias=0.02), autopilot, 30.0, depth_change_at=1.0,
                               excitation=make_excitation('prbs', 0.03, 0.5, 1.0, seed=3), noise_std=(5e-4, 5e-3), seed=3).record
    log = tmp_path / 'log.csv'
    write_csv_log(log, rec)
    out = tmp_path / 'd.json'
    proc = run('diagnose', str(log), '--init', 'true', '--free', 'Z_w,Z_q,M_w,M_q,Z_de,M_de', '--workers', '2', '--json', str(out))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith('verdict: explained (effects: elevator_bias)')
    doc = json.loads(out.read_text())
    # a delay fits 23.8 above in BIC, 1.8 of the standard errors the noise gives that gap:
    # short of the 99 % level, so said to be an alternative (evidence.vuong_statistic)
    assert doc['effect'] == 'elevator_bias' and doc['alternatives'] == {'elevator_bias': ['actuator_delay']}
    fitted = doc['coefficients']['elevator_bias']
    assert abs(fitted['value'] - 0.02) <= 3 * fitted['std']
    assert doc['cost_after'] < doc['cost_before']
    assert {c['name'] for c in doc['candidates'] if c['round'] == 1} == set(EFFECT_LIBRARY)


def test_fit_takes_priors_from_a_file_and_names_a_bad_one(log_csv, tmp_path):
    good = tmp_path / 'priors.yaml'
    good.write_text('M_wdot: {value: -0.001132, std: 0.0001}\n', encoding='utf-8')
    out = tmp_path / 'fit.json'
    proc = run('fit', str(log_csv), '--weights', '1e8,1e8', '--priors', str(good), '--intervals', 'linearised', '--json', str(out), '-q')
    assert proc.returncode in (0, 3), proc.stderr
    doc = json.loads(out.read_text())
    assert doc['coefficients']['M_wdot']['std'] <= 0.0001 * 1.0001  # never looser than the prior
    bad = tmp_path / 'bad.yaml'
    bad.write_text('M_wdot: {value: -0.001, std: -1}\n', encoding='utf-8')
    proc = run('fit', str(log_csv), '--priors', str(bad), '-q')
    assert proc.returncode == 1 and proc.stderr.strip() == f"ERROR: {bad}: prior 'M_wdot' std must be positive, got -1.0"
    proc = run('fit', str(log_csv), '--weights', 'paper', '--priors', str(good), '-q')
    assert proc.returncode == 1 and "priors need weights='noise'" in proc.stderr


def test_fit_of_an_mcap_cut_in_its_footer_warns_and_fits(tmp_path, table1_rounded):
    from tests.io.test_bag import _vehicle_messages
    from vehicle_sysid.io.bag import write_bag

    bag = write_bag(tmp_path / 'bag', _vehicle_messages(table1_rounded), storage='mcap')
    [mcap_file] = sorted(bag.glob('*.mcap'))
    broken = tmp_path / 'broken.mcap'
    broken.write_bytes(mcap_file.read_bytes()[:-40])
    proc = run('fit', str(broken), '--free', 'M_q,M_de', '--init', 'true', '-q', cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert 'warning: broken.mcap is cut short (it ends inside a record, or its summary is missing): 127 intact messages' \
        in proc.stderr


def test_a_fit_can_start_from_the_json_of_the_last_fit(log_csv, tmp_path):
    first, second = tmp_path / 'first.json', tmp_path / 'second.json'
    assert run('fit', str(log_csv), '--weights', 'paper', '--json', str(first), '-q').returncode == 0
    proc = run('fit', str(log_csv), '--weights', 'paper', '--init', str(first), '--json', str(second), '-q')
    assert proc.returncode == 0, proc.stderr
    a = json.loads(first.read_text())['coefficients']
    start = {line.split()[0]: float(line.split()[1]) for line in proc.stdout.splitlines() if line.split()[:1] and line.split()[0] in a}
    assert start == pytest.approx({n: a[n]['value'] for n in a}, rel=1e-5)  # the start column is the last result
    assert json.loads(second.read_text())['cost'] <= json.loads(first.read_text())['cost'] * 1.001


def test_a_log_with_surface_time_fits_as_its_submerged_span_alone(tmp_path):
    """40 % of the log at the surface (other physics): --submerged fits only the dive."""
    import numpy as np

    from vehicle_sysid.testing import Scenario, make_log

    dive = make_log(Scenario(duration=20.0, excitation='3-2-1-1', unit=0.5, seed=502, depth_change_at=1.0)).record
    rng = np.random.default_rng(3)
    surface_t = np.arange(0.0, 13.35, 0.05)
    rows = [(t, rng.normal(0, 0.05), rng.normal(0, 0.02), 0.1 + 0.02 * rng.normal()) for t in surface_t]
    rows += [(t + 13.35, u, p, d) for t, u, p, d in zip(dive.time, dive.elevator, dive.pitch, dive.depth)]
    fmt = tmp_path / 'format.yaml'
    fmt.write_text('columns: {time: t, elevator: fin, pitch: theta, depth: z}\nsubmerged: {depth: 0.5, min_duration: 5.0}\n')
    whole = tmp_path / 'whole.csv'
    def cell(v: float) -> str:
        return '' if np.isnan(v) else repr(float(v))

    whole.write_text('t,fin,theta,z\n' + ''.join(f'{cell(t)},{cell(u)},{cell(p)},{cell(d)}\n' for t, u, p, d in rows))
    alone = tmp_path / 'dive.csv'
    write_csv_log(alone, dive)
    six = 'Z_w,Z_q,M_w,M_q,Z_de,M_de'
    a, b = tmp_path / 'a.json', tmp_path / 'b.json'
    proc = run('fit', str(whole), '--format', str(fmt), '--init', 'true', '--free', six, '--json', str(a), '-q')
    assert proc.returncode == 0, proc.stderr
    assert 'spans fitted (submerged: depth >= 0.5 m for >= 5 s): 13.35-33.35 s' in proc.stderr
    assert run('fit', str(alone), '--init', 'true', '--free', six, '--json', str(b), '-q').returncode == 0
    fitted, reference = json.loads(a.read_text()), json.loads(b.read_text())
    assert fitted['spans'] == [[13.35, 33.35]] and reference['spans'] is None
    for name in six.split(','):
        assert fitted['coefficients'][name]['value'] == pytest.approx(reference['coefficients'][name]['value'], rel=1e-6), name


def test_record_errors_are_one_line_on_stderr_with_exit_1(tmp_path):
    import importlib.util

    if importlib.util.find_spec('rclpy') is None and os.environ.get('VEHICLE_SYSID_REQUIRE_ROS') != '1':
        pytest.skip('record needs rclpy (scripts/test.sh sets it up)')
    (tmp_path / 'a_file').write_text('not a directory')
    proc = run('record', str(tmp_path / 'a_file' / 'bag'), '--duration', '1')
    assert proc.returncode == 1
    assert proc.stdout == ''
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'ERROR: cannot create bag {tmp_path}/a_file/bag'), proc.stderr


def _corpus_cases():
    from pathlib import Path

    import yaml

    folder = Path(__file__).resolve().parent / 'data' / 'hostile'
    return folder, yaml.safe_load((folder / 'expected.yaml').read_text())


@pytest.mark.parametrize('case', _corpus_cases()[1], ids=lambda c: ' '.join(c['args'][1:]))
def test_the_hostile_input_corpus(case):
    import time as _time

    folder, _ = _corpus_cases()
    start = _time.monotonic()
    proc = subprocess.run([sys.executable, '-m', 'vehicle_sysid.cli', *case['args'], '-q'], capture_output=True, text=True,
                          cwd=folder, timeout=60)
    assert _time.monotonic() - start < 30
    assert proc.returncode == case['exit'], proc.stderr[-2000:]
    assert 'Traceback' not in proc.stderr
    if 'error' in case:
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(case['error']), proc.stderr
