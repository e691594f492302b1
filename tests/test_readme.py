"""The README's measured numbers are the recorded benchmark results in docs/, as printed.

The benchmarks themselves pin the results to the code (``bench_coverage.py --check
docs/coverage.json`` exits 1 when a case comes out different); these tests pin the
README to those results, so neither can drift from the other unnoticed.
"""

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
README = (ROOT / 'README.md').read_text(encoding='utf-8')

#: the README's coverage table rows and the benchmark cases behind them
COVERAGE_ROWS = {
    'seed torpedo, six free, 20 s doublets at 20 Hz': 'seed-6free-20Hz',
    'seed torpedo, six free, 30 s, measured at 5 Hz': 'seed-6free-sparse-5Hz',
    'NPS AUV II (Healey & Lienard), six free, 40 s at 10 Hz': 'nps-auv-ii-6free-10Hz',
}


def _docs(name: str):
    return json.loads((ROOT / 'docs' / name).read_text(encoding='utf-8'))


def _row(label: str) -> list[str]:
    line = next(line for line in README.splitlines() if line.startswith(f'| {label} |'))
    return [cell.strip() for cell in line.strip('|').split('|')][1:]


@pytest.mark.parametrize('label, case', COVERAGE_ROWS.items())
def test_the_coverage_table_is_the_recorded_coverage_run(label, case):
    recorded = {r['case']: r for r in _docs('coverage.json')}[case]
    coverage, z2, width, converged = _row(label)
    assert coverage == f"{100 * recorded['coverage']:.1f} %"
    assert z2 == f"{recorded['mean_z2']:.2f}"
    assert width == f"{recorded['median_width_over_crb']:.2f}"
    assert converged == f"{recorded['converged']}/{recorded['fits']}"


def test_the_ten_free_row_is_the_recorded_coverage_run():
    recorded = {r['case']: r for r in _docs('coverage.json')}['seed-10free-30s-prbs']
    coverage, z2, _, converged = _row('seed torpedo, ten free, 30 s PRBS')
    unbounded = 1 - recorded['bounded_intervals'] / recorded['intervals']
    assert coverage == (f"{100 * recorded['coverage']:.2f} %, but {100 * unbounded:.0f} % of the intervals unbounded "
                        f"(\"not determined\"); the {recorded['bounded_intervals']} bounded ones "
                        f"{100 * recorded['bounded_coverage']:.1f} %")
    assert z2 == f"{recorded['mean_z2']:.2f}" and converged == f"{recorded['converged']}/{recorded['fits']}"


def test_the_status_lines_are_the_recorded_diagnosis_running_and_bound_results():
    firsts = (2000, 3000, 5000, 6000, 7000, 8000, 9000, 10000, 11000, 12000, 13000, 14000, 15000, 16000, 17000, 18000, 19000,
              21000, 22000, 23000, 23400, 23600, 24000, 24400)
    sets = [_docs(f"diagnosis_heldout_{first}.json") for first in firsts]
    text = ' '.join(README.split())

    def clean(s):
        return s['counts']['clean'] + s['counts']['unexplained_clean'] + s['counts']['false_alarm']

    newest = sets[-1]
    assert (f"visible effect {100 * newest['rates']['correct_of_visible']:.1f} % named correctly or as an honest alias, "
            f"{100 * newest['rates']['wrong_of_visible']:.1f} % wrongly, and an effect was named on "
            f"{newest['counts']['false_alarm']} of {clean(newest)} clean logs") in text
    correct, wrong = ([100 * s['rates'][key] for s in sets] for key in ('correct_of_visible', 'wrong_of_visible'))
    count = {17: 'seventeen', 18: 'eighteen', 19: 'nineteen', 20: 'twenty', 21: 'twenty-one', 22: 'twenty-two', 23: 'twenty-three',
             24: 'twenty-four', 25: 'twenty-five'}[len(sets)]
    assert f"over all {count} held-out sets" in text
    assert (f"{min(correct):.1f}-{max(correct):.1f} % correct, {min(wrong):.1f}-{max(wrong):.1f} % wrongly, an effect "
            f"named on {sum(s['counts']['false_alarm'] for s in sets)} of {sum(clean(s) for s in sets)} clean logs") in text
    runs = _docs('running_montecarlo.json')
    covered = [c for run in runs for c in run['covered'].values()]
    assert f"{len(runs)} seeds over DDS: its intervals hold\n  the truth {100 * sum(covered) / len(covered):.1f} %" in README
    bound = _docs('crb_running.json')['relative_crb']['ten free, no priors']
    low, high = (100 * min(bound[n] for n in ('Z_de', 'M_de', 'M_w', 'M_q')),
                 100 * max(bound[n] for n in ('Z_de', 'M_de', 'M_w', 'M_q')))
    assert re.search(rf'those data is {low:.0f}-{high:.0f} % of Z_de, M_de, M_w, M_q', README)


def test_the_speed_status_line_is_the_recorded_kernel_benchmark():
    recorded = _docs('kernel_benchmark.json')
    compiled = recorded['numba']
    fit_cli = sorted(recorded['cli_fit_s']['auto'])[len(recorded['cli_fit_s']['auto']) // 2]
    text = ' '.join(README.split())
    assert f"one 5-s simulation with its sensitivities {compiled['simulation_with_sensitivities_us']:.0f} us" in text
    assert f"the Table-1 fit takes {compiled['table1_fit_ms']:.0f} ms in a process" in text
    assert f"`vehicle-sysid fit` of the Table-1 data {fit_cli:.1f} s from process start" in text
    assert f"`diagnose` of a 30-s log about {compiled['diagnose_30s_s']['median']:.1f} s with 2 workers" in text
    assert f"a 2-minute log {compiled['diagnose_120s_s']['median']:.1f} s" in text
