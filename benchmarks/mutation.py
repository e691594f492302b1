"""Mutation testing of the core: does the suite fail when the code is wrong?

A mutant is the package with one small change (an operator swapped, a comparison made
strict, a constant moved, a condition negated).  Each mutant is written into a scratch
copy of the checkout and the tests are run against it (``pytest -x``): first the
mutated module's own test files (``FIRST_PASS``), then, if they all pass, every test
that needs no ROS.  A mutant is *killed* when a test fails (or the run exceeds its time
limit: a hang is caught too), and *survives* when every test passes.

Two sets:

``named``
    The mutants of issue #18 (each of which once survived the whole suite) plus a few
    more of the same kind, written out by hand below.
``sample``
    Mutants drawn at random (seeded) from every mutation site of the core modules
    below; the killed fraction estimates the mutation score, with a 95 % Wilson interval.
``rerun``
    The survivors of an earlier run, against the tree as it is now (after tests were
    added for them).

Run (about 3-5 min per surviving mutant, seconds to a minute per killed one):

    .venv/bin/python benchmarks/mutation.py named --out docs/mutation_named.json
    .venv/bin/python benchmarks/mutation.py sample --count 60 --seed 0 --out docs/mutation_sample.json
    .venv/bin/python benchmarks/mutation.py rerun docs/mutation_sample.json --out docs/mutation_rerun.json

Equivalent survivors (a change that cannot alter behaviour) are listed with the reason
in docs/mutation.md; that file is written by hand from these JSON files.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE = 'vehicle_sysid/core'
#: the modules sampled (issue #18: model, simulation, estimation, residuals, diagnosis,
#: identifiability, and the pieces estimation is made of)
MODULES = ('model', 'simulation', 'estimation', 'step_rules', 'problem', 'uncertainty', 'noise', 'residuals',
           'evidence', 'diagnosis', 'identifiability')
#: every test that needs no ROS: the suite a core mutant is judged by
SUITE = ('tests/core', 'tests/testing', 'tests/io', 'tests/test_cli.py')
#: not judges of a mutant: the time-budgeted fuzzer (its verdict depends on the machine's load)
DESELECTED = ('tests/io/test_fuzzing.py::test_coverage_guided_fuzzing_for_30_seconds_finds_nothing',)
#: the first, fast pass per module: its own tests (a survivor then meets the whole suite)
FIRST_PASS = {
    'model': ('tests/core/test_model.py', 'tests/testing/test_truth.py', 'tests/core/test_simulation.py'),
    'simulation': ('tests/core/test_simulation.py', 'tests/testing/test_truth.py'),
    'estimation': ('tests/core/test_estimation.py', 'tests/core/test_table1.py'),
    'step_rules': ('tests/core/test_table1.py', 'tests/core/test_estimation.py'),
    'problem': ('tests/core/test_estimation.py', 'tests/core/test_table1.py'),
    'uncertainty': ('tests/core/test_uncertainty.py', 'tests/testing/test_coverage.py'),
    'noise': ('tests/core/test_noise.py',),
    'residuals': ('tests/core/test_residuals.py',),
    'evidence': ('tests/core/test_evidence.py',),
    'diagnosis': ('tests/core/test_diagnosis.py',),
    'identifiability': ('tests/core/test_identifiability.py', 'tests/core/test_table1.py'),
}
IGNORED = shutil.ignore_patterns('.venv', '.ros_ws', '.git', 'build', 'install', 'log', '__pycache__', '*.egg-info',
                                 'docs', '.pytest_cache')


@dataclass
class Mutant:
    """One change to one module: ``original`` (exact text, occurring once) -> ``mutated``."""

    module: str
    line: int
    original: str
    mutated: str
    label: str = ''


@dataclass
class Outcome:
    mutant: Mutant
    status: str  # killed | survived | timeout | invalid
    seconds: float
    detail: str


# ------------------------------------------------------------------------ named mutants
NAMED = [
    ('noise', 'var = float(d @ d / d.size) / 20.0', 'var = float(d @ d / d.size) / 21.0', 'noise-weight divisor 20 -> 21'),
    ('diagnosis', 'return min(self.p_value.values()) >= self.alpha / 2',
     'return min(self.p_value.values()) >= self.alpha', 'whiteness threshold alpha instead of alpha/2'),
    ('diagnosis', 'return min(self.p_value.values()) >= self.alpha / 2',
     'return min(self.p_value.values()) >= self.alpha / 20', 'whiteness threshold alpha/20'),
    ('residuals', 'p = float(chdtrc(max_lag, q))', 'p = float(chdtrc(max_lag + 10, q))', 'Ljung-Box degrees of freedom + 10'),
    ('step_rules', 'mu = 0.5 if lam > 1 else 1 / (1 + lam)', 'mu = 1.0', "the paper's Eq. 15 step with mu = 1"),
    ('diagnosis', 'threshold = ctx.alpha / max(len(judged), 1)', 'threshold = ctx.alpha', 'no Bonferroni over candidates'),
    ('diagnosis', 'state.alternatives[best.name] = [c.name for c in significant if c is not best and (',
     'state.alternatives[best.name] = [c.name for c in [] if c is not best and (', 'alternatives never reported'),
    ('uncertainty', 'std = np.sqrt(np.maximum(np.diag(cov), 0.0))', 'std = 3 * np.sqrt(np.maximum(np.diag(cov), 0.0))',
     'every standard error x3'),
    ('estimation', "return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / spread))",
     "return float(100.0 * (1.0 - np.linalg.norm(y - yhat) ** 2 / spread ** 2))", 'fit percent with squared norms'),
    ('uncertainty', 'std = np.sqrt(np.maximum(np.diag(cov), 0.0))', 'std = 0.5 * np.sqrt(np.maximum(np.diag(cov), 0.0))',
     'every standard error halved'),
    ('residuals', 'return n * (n + 2) * np.sum(acf**2 / (n - k), axis=0)', 'return n * (n + 2) * np.sum(acf**2 / n, axis=0)',
     'Ljung-Box without the (n - k) weights'),
]


def named_mutants() -> list[Mutant]:
    mutants = []
    for module, original, mutated, label in NAMED:
        text = _source(module)
        if text.count(original) != 1:
            raise SystemExit(f'ERROR: named mutant {label!r}: {original!r} occurs {text.count(original)} times in {module}')
        line = text[: text.index(original)].count('\n') + 1
        mutants.append(Mutant(module, line, original, mutated, label))
    return mutants


# ------------------------------------------------------------------------ sampled mutants
_BINOP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.Pow: ast.Mult}
_CMPOP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq, ast.NotEq: ast.Eq,
          ast.In: ast.NotIn, ast.NotIn: ast.In, ast.Is: ast.IsNot, ast.IsNot: ast.Is}


def _variants(node: ast.AST) -> list[ast.AST]:
    """The mutated copies of one expression node (its children unchanged)."""
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOP:
        return [ast.BinOp(node.left, _BINOP[type(node.op)](), node.right)]
    if isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in _CMPOP:
        return [ast.Compare(node.left, [_CMPOP[type(node.ops[0])]()], node.comparators)]
    if isinstance(node, ast.BoolOp):
        return [ast.BoolOp(ast.Or() if isinstance(node.op, ast.And) else ast.And(), node.values)]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
        return [node.operand]
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        value = node.value
        moved = value + 1 if isinstance(value, int) else (1.0 if value == 0 else value * 1.5)
        return [ast.Constant(moved)]
    return []


def _skipped_ranges(tree: ast.Module) -> list[tuple[int, int]]:
    """Lines that are not behaviour: docstrings, annotations, f-strings, __all__."""
    ranges = []
    for node in ast.walk(tree):
        if isinstance(node, ast.AnnAssign):
            ranges.append((node.annotation.lineno, node.annotation.end_lineno))
        if isinstance(node, ast.JoinedStr) or (
                isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)):
            ranges.append((node.lineno, node.end_lineno))
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == '__all__' for t in node.targets):
            ranges.append((node.lineno, node.end_lineno))
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            annotations = [a.annotation for a in node.args.args + node.args.kwonlyargs] + [node.returns]
            ranges.extend((a.lineno, a.end_lineno) for a in annotations if a is not None)
    return ranges


def site_mutants(module: str) -> list[Mutant]:
    """Every single-node mutant of ``module``, as exact text replacements of one line."""
    text = _source(module)
    lines = text.splitlines(keepends=True)
    tree = ast.parse(text)
    skipped = _skipped_ranges(tree)
    mutants = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.expr) or node.lineno != node.end_lineno:
            continue
        if any(lo <= node.lineno <= hi for lo, hi in skipped):
            continue
        segment = ast.get_source_segment(text, node)
        for variant in _variants(node):
            line = lines[node.lineno - 1]
            start, end = _byte_to_char(line, node.col_offset), _byte_to_char(line, node.end_col_offset)
            # parenthesised: the replacement keeps its own precedence inside the line
            new_line = line[:start] + '(' + ast.unparse(variant) + ')' + line[end:]
            mutants.append(Mutant(module, node.lineno, line.rstrip('\n'), new_line.rstrip('\n'),
                                  f'{segment} -> {ast.unparse(variant)}'))
    return mutants


def _byte_to_char(line: str, offset: int) -> int:
    return len(line.encode()[:offset].decode())


def _source(module: str) -> str:
    return (ROOT / CORE / f'{module}.py').read_text()


# ------------------------------------------------------------------------ running
def _scratch() -> Path:
    scratch = Path(tempfile.mkdtemp(prefix='vehicle_sysid_mutation_')) / 'repo'
    shutil.copytree(ROOT, scratch, ignore=IGNORED)
    return scratch


def _pytest(scratch: Path, targets: list[str], timeout: float) -> tuple[str, float, str]:
    env = dict(os.environ, PYTHONPATH=str(scratch), PYTHONDONTWRITEBYTECODE='1')
    env.pop('VEHICLE_SYSID_REQUIRE_ROS', None)
    command = [sys.executable, '-m', 'pytest', '-x', '-q', '-p', 'no:cacheprovider', '--ignore=tests/nodes',
               *(f'--deselect={d}' for d in DESELECTED), *targets]
    start = time.perf_counter()
    try:
        done = subprocess.run(command, cwd=scratch, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return 'timeout', time.perf_counter() - start, f'over {timeout:.0f} s'
    seconds = time.perf_counter() - start
    failed = [ln for ln in done.stdout.splitlines() if ln.startswith(('FAILED', 'ERROR'))]
    if done.returncode == 0:
        return 'survived', seconds, ''
    return 'killed', seconds, failed[0] if failed else done.stdout.strip().splitlines()[-1][:200]




def run(mutants: list[Mutant], baseline_seconds: float, on_outcome=None) -> list[Outcome]:
    """Every mutant's outcome; ``on_outcome(outcomes)`` after each (to keep partial results on disk)."""
    scratch = _scratch()
    outcomes = []
    try:
        # the unmutated suite must pass in the scratch copy, or every mutant would look killed
        status, seconds, detail = _pytest(scratch, list(SUITE), 3 * baseline_seconds)
        if status != 'survived':
            raise SystemExit(f'ERROR: the unmutated suite does not pass in the scratch copy ({status}: {detail})')
        print(f'unmutated suite passes ({seconds:.0f} s)', file=sys.stderr, flush=True)
        for k, mutant in enumerate(mutants, 1):
            path = scratch / CORE / f'{mutant.module}.py'
            original = path.read_text()
            lines = original.splitlines(keepends=True)
            index = _line_of(lines, mutant)
            if index is None:
                outcomes.append(Outcome(mutant, 'invalid', 0.0, f'line {mutant.line} does not hold the original'))
                continue
            lines[index] = lines[index].replace(mutant.original, mutant.mutated, 1)
            mutated = ''.join(lines)
            try:
                compile(mutated, str(path), 'exec')
            except SyntaxError as err:
                outcomes.append(Outcome(mutant, 'invalid', 0.0, str(err)))
                continue
            path.write_text(mutated)
            try:
                first = list(FIRST_PASS.get(mutant.module, ('tests/core',)))
                status, seconds, detail = _pytest(scratch, first, 3 * baseline_seconds)
                if status == 'survived':
                    status, more, detail = _pytest(scratch, list(SUITE), 3 * baseline_seconds)
                    seconds += more
            finally:
                path.write_text(original)
            outcomes.append(Outcome(mutant, status, seconds, detail))
            if on_outcome is not None:
                on_outcome(outcomes)
            print(f'[{k}/{len(mutants)}] {status:8s} {seconds:6.1f} s  {mutant.module}:{mutant.line}  '
                  f'{mutant.label}  {detail}', file=sys.stderr, flush=True)
    finally:
        shutil.rmtree(scratch.parent, ignore_errors=True)
    return outcomes


def _line_of(lines: list[str], mutant: Mutant) -> int | None:
    """Index of the mutant's line: its recorded number, or (the code moved since) the one line holding its text."""
    if mutant.line - 1 < len(lines) and mutant.original in lines[mutant.line - 1]:
        return mutant.line - 1
    hits = [k for k, line in enumerate(lines) if mutant.original in line]
    return hits[0] if len(hits) == 1 else None


def survivors_of(path: Path) -> list[Mutant]:
    """The surviving mutants recorded in an earlier run's JSON (to check that new tests kill them)."""
    return [Mutant(**m) for m in json.loads(path.read_text())['survivors']]


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (centre - half, centre + half)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('which', choices=('named', 'sample', 'rerun'))
    parser.add_argument('previous', nargs='?', type=Path, help='rerun: the JSON of an earlier run, whose survivors are run again')
    parser.add_argument('--count', type=int, default=80, help='sampled mutants (sample)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--modules', default=','.join(MODULES))
    parser.add_argument('--baseline', type=float, default=200.0, help='seconds of an unmutated suite run (timeouts are 3x)')
    parser.add_argument('--out', type=Path)
    args = parser.parse_args()
    if args.which == 'named':
        mutants = named_mutants()
    elif args.which == 'rerun':
        if args.previous is None:
            raise SystemExit('ERROR: rerun needs the JSON of an earlier run')
        mutants = survivors_of(args.previous)
    else:
        sites = [m for module in args.modules.split(',') for m in site_mutants(module)]
        mutants = random.Random(args.seed).sample(sites, min(args.count, len(sites)))
        print(f'{len(sites)} mutation sites; running {len(mutants)} (seed {args.seed})', file=sys.stderr)
    outcomes = run(mutants, args.baseline, on_outcome=lambda done: _write(args, done, len(mutants)))
    summary = _write(args, outcomes, len(mutants))
    print(f'killed {summary["killed"]} of {summary["mutants"]} ({100 * summary["score"]:.1f} %, 95 % interval '
          f'{100 * summary["score_interval_95"][0]:.0f}-{100 * summary["score_interval_95"][1]:.0f} %)')
    for o in outcomes:
        if o.status == 'survived':
            print(f'  survived  {o.mutant.module}:{o.mutant.line}  {o.mutant.label}')


def _write(args: argparse.Namespace, outcomes: list[Outcome], planned: int) -> dict:
    """The summary of the outcomes so far, written to ``args.out`` (after every mutant: a stopped run keeps them)."""
    valid = [o for o in outcomes if o.status != 'invalid']
    killed = sum(o.status in ('killed', 'timeout') for o in valid)
    lo, hi = wilson(killed, len(valid))
    summary = {'which': args.which, 'seed': args.seed, 'planned': planned, 'mutants': len(valid), 'killed': killed,
               'score': killed / len(valid) if valid else math.nan, 'score_interval_95': [lo, hi],
               'survivors': [asdict(o.mutant) for o in valid if o.status == 'survived'],
               'outcomes': [{**asdict(o.mutant), 'status': o.status, 'seconds': round(o.seconds, 1), 'detail': o.detail}
                            for o in outcomes]}
    if args.out:
        args.out.write_text(json.dumps(summary, indent=1) + '\n')
    return summary


if __name__ == '__main__':
    main()
