"""Finding a batch's logs and keying them by content."""

import pytest

from vehicle_sysid.batch.errors import BatchError
from vehicle_sysid.batch.inputs import content_key, find_logs


def test_files_directories_and_globs_expand_in_order_without_repeats(tmp_path):
    for name in ('b.csv', 'a.csv', 'notes.md'):
        (tmp_path / name).write_text('x')
    bag = tmp_path / 'bag'
    bag.mkdir()
    (bag / 'metadata.yaml').write_text('x')
    (bag / 'bag_0.mcap').write_text('x')
    logs = find_logs([str(tmp_path), str(tmp_path / '*.csv')])
    assert [p.name for p in logs] == ['a.csv', 'b.csv', 'bag']  # the bag is one log, notes.md no log


def test_an_input_that_matches_nothing_is_named(tmp_path):
    with pytest.raises(BatchError, match=r'nothing-\*\.csv: matches no file or directory'):
        find_logs([str(tmp_path / 'nothing-*.csv')])
    with pytest.raises(BatchError, match='no logs found in'):
        find_logs([str(tmp_path)])


def test_the_key_is_the_content_and_the_options_not_the_name(tmp_path):
    a, b, c = tmp_path / 'a.csv', tmp_path / 'b.csv', tmp_path / 'c.csv'
    a.write_text('time\n1\n')
    b.write_text('time\n1\n')
    c.write_text('time\n2\n')
    assert content_key(a, 'o') == content_key(b, 'o')
    assert content_key(a, 'o') != content_key(c, 'o')
    assert content_key(a, 'o') != content_key(a, 'other options')
