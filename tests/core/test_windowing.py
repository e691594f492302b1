import math
import random

import pytest

from vehicle_sysid.core.errors import ModelError
from vehicle_sysid.core.windowing import SampleWindows


def _feed(w, t, pitch=0.01, pending=None, rng=None):
    for kind, v in (('elevator', 0.1), ('pitch', pitch), ('depth', 1.0)):
        w.add(kind, t, v)
        assert w.accounting()['balanced']
    while w.due():
        win = w.cut()
        assert w.accounting()['balanced']
        if win.ok:
            pending.append(win)
    while pending and rng.random() < 0.3:
        win = pending.pop(0)
        if rng.random() < 0.7:
            w.mark_used(win)
        else:
            w.mark_failed(win, 'not converged')
        assert w.accounting()['balanced']


@pytest.mark.parametrize('seed', range(5))
def test_every_sample_is_used_dropped_or_buffered_through_faults(seed):
    rng = random.Random(seed)
    w, pending = SampleWindows(3.0, 1.5, 40, 0.3), []
    for k in range(240):
        t = 1000 + k * 0.05
        if 1006 < t < 1007:
            continue  # a silence: windows across it are rejected
        _feed(w, t, math.nan if k == 20 else 0.01, pending, rng)
        if k == 30:
            _feed(w, t, 0.01, pending, rng)  # duplicates
        if k == 40:
            _feed(w, t - 0.12, 0.01, pending, rng)  # out of order
    for k in range(60):
        _feed(w, 1000 + k * 0.05, 0.01, pending, rng)  # time jumps back 12 s
    for win in pending:
        w.mark_used(win)
    w.flush()
    account = w.accounting()
    assert account['balanced'] and account['buffered'] == 0
    assert account['dropped']['not finite'] == 1
    assert account['dropped']['duplicate stamp'] == 3
    assert account['dropped']['stamp out of order'] == 3
    assert account['dropped']['flushed: time jumped backwards'] > 0
    assert any(k.startswith('window rejected: gap in the data') for k in account['dropped'])
    assert account['used'] > 0


def test_no_window_spans_a_gap():
    w = SampleWindows(2.0, 1.0, 10, 0.3)
    rejected = []
    for k in range(100):
        t = k * 0.05
        if 2.0 < t < 2.6:
            continue
        for kind in ('elevator', 'pitch', 'depth'):
            w.add(kind, t, 0.0)
        while w.due():
            win = w.cut()
            if win.start < 2.6 and win.end > 2.0:
                assert not win.ok
                rejected.append(win.reason)
    assert rejected and all('gap in the data' in r or 'no elevator command at the window start' in r for r in rejected)


def test_window_arguments_are_validated():
    with pytest.raises(ModelError, match='window length must be a positive number'):
        SampleWindows(length=0)
    with pytest.raises(ModelError, match='would skip data'):
        SampleWindows(length=1.0, step=2.0)


def _stream(w, times, windows):
    for t in times:
        for kind in ('elevator', 'pitch', 'depth'):
            w.add(kind, t, 0.0)
            assert w.accounting()['balanced']
        while w.due():
            win = w.cut()
            if win is None:
                break
            windows.append(win)


def test_one_stamp_far_in_the_future_is_dropped_and_cuts_no_windows():
    w, windows = SampleWindows(5.0, 1.0, 20, 0.5), []
    _stream(w, [k * 0.05 for k in range(100)], windows)
    before = len(windows)
    for kind in ('elevator', 'pitch', 'depth'):
        w.add(kind, 1e5, 0.0)  # one message with a clock glitch: 28 hours ahead
    _stream(w, [5.0 + k * 0.05 for k in range(100)], windows)
    assert w.accounting()['dropped'] == {'stamp far ahead of the stream': 3}
    assert len(windows) - before == 5  # the windows ending at 5 ... 9 s, as without the glitch
    assert all(win.ok for win in windows) and w.epochs == 0


def test_a_real_jump_forward_is_followed_without_a_window_per_empty_step():
    w, windows = SampleWindows(5.0, 1.0, 20, 0.5), []
    _stream(w, [k * 0.05 for k in range(120)], windows)
    _stream(w, [86400.0 + k * 0.05 for k in range(120)], windows)  # the recording resumes a day later
    assert len(windows) < 20  # not 86 400 empty ones
    late = [win for win in windows if win.start >= 86400.0 - 1e-6]
    assert late and all(win.ok for win in late)
    w.flush()
    account = w.accounting()
    assert account['balanced'] and 'stamp far ahead of the stream' not in account['dropped']


def test_a_refused_sample_is_received_and_dropped_with_its_reason():
    from vehicle_sysid.core.windowing import SampleWindows

    windows = SampleWindows(5.0, 1.0)
    windows.refuse('elevator', 'no clock yet for a header-less message')
    account = windows.accounting()
    assert account['received'] == 1 and account['dropped'] == {'no clock yet for a header-less message': 1}
    assert account['balanced']
