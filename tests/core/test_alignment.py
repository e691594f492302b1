"""Aligning asynchronous samples into a record: nothing merged, reordered or left out unsaid."""

import numpy as np
import pytest

from vehicle_sysid.core.alignment import record_from_samples
from vehicle_sysid.core.errors import DataError

T = np.arange(10) * 0.1
U = 0.01 * np.arange(10)


def test_clean_samples_give_one_row_per_stamp_and_no_notes():
    rec = record_from_samples(T, U, T, 0.1 * T, T, 2 * T)
    assert len(rec.time) == 10 and rec.notes == ()
    np.testing.assert_allclose(rec.elevator, U)


def test_a_duplicate_stamp_keeps_the_later_sample_and_says_so():
    pt = np.concatenate([T, [T[3]]])  # a second sample stamped as the fourth
    pv = np.concatenate([0.1 * T, [0.9]])
    rec = record_from_samples(T, U, pt, pv, T, 2 * T)
    assert rec.pitch[3] == 0.9
    assert '1 pitch sample(s) share a stamp with an earlier one (the later one kept)' in rec.notes


def test_backwards_stamps_are_put_in_order_and_counted():
    rec = record_from_samples(T[::-1], U[::-1], T[::-1], (0.1 * T)[::-1], T, 2 * T)
    np.testing.assert_allclose(rec.elevator, U)  # the command that was sent at each time
    assert '9 elevator stamp(s) earlier than the one before; samples put in stamp order' in rec.notes
    assert '9 pitch stamp(s) earlier than the one before; samples put in stamp order' in rec.notes


def test_measurements_before_the_first_command_are_counted_as_unused():
    rec = record_from_samples(T[3:], U[3:], T, 0.1 * T, T, 2 * T)
    assert len(rec.time) == 7
    assert '3 pitch sample(s) before the first elevator command (t = 0.3 s) not used' in rec.notes
    assert '3 depth sample(s) before the first elevator command (t = 0.3 s) not used' in rec.notes


def test_commands_all_on_one_stamp_are_named_as_unset_header_stamps():
    with pytest.raises(DataError, match=r'all 10 elevator commands carry the same stamp \(0 s\): the header stamps were not set'):
        record_from_samples(np.zeros(10), U, np.zeros(10), U, np.zeros(10), U, name='bag')
