"""Coverage-guided fuzz target (atheris) for every reader of the product.

The first byte picks the reader: CSV log, vehicle YAML, coefficient YAML, rosbag2
metadata.yaml, bare MCAP, rosbag2 sqlite3 file, log format file (YAML), a log read
through a whitespace format.  The corpus holds YAML alias bombs and oversized files
for the YAML paths.  Any exception other than the product's
own ReaderError/SysidError is a finding.

    python fuzz/fuzz_readers.py -max_total_time=60 fuzz/corpus    # run
    python fuzz/fuzz_readers.py fuzz/crashers/*                    # replay findings
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import atheris

with atheris.instrument_imports():
    from vehicle_sysid.core.errors import SysidError
    from vehicle_sysid.io.bag import open_log, read_bag_record
    from vehicle_sysid.io.csv_log import read_csv_log
    from vehicle_sysid.io.log_format import read_formatted_log, read_log_format
    from vehicle_sysid.io.yaml_file import read_coefficients, read_vehicle

WORK = Path(tempfile.mkdtemp(prefix='vsid-fuzz-'))


def read_with(kind: int, payload: bytes) -> None:
    if kind == 0:
        path = WORK / 'log.csv'
        path.write_bytes(payload)
        read_csv_log(path)
    elif kind == 1:
        path = WORK / 'vehicle.yaml'
        path.write_bytes(payload)
        read_vehicle(path)
    elif kind == 2:
        path = WORK / 'coefficients.yaml'
        path.write_bytes(payload)
        read_coefficients(path, ('Z_w', 'M_w'))
    elif kind == 3:
        bag = WORK / 'bag'
        bag.mkdir(exist_ok=True)
        (bag / 'metadata.yaml').write_bytes(payload)
        open_log(bag)
    elif kind == 4:
        path = WORK / 'file.mcap'
        path.write_bytes(payload)
        read_bag_record(path)
    elif kind == 5:
        path = WORK / 'file.db3'
        path.write_bytes(payload)
        read_bag_record(path)
    elif kind == 6:
        path = WORK / 'format.yaml'
        path.write_bytes(payload)
        read_log_format(path)
    else:
        fmt = WORK / 'whitespace.yaml'
        fmt.write_text('delimiter: whitespace\nheader: false\ncolumns: {time: 1, elevator: [2, 3], pitch: 4, depth: 5}\n'
                       'units: {pitch: deg}\nmissing: [999]\n')
        path = WORK / 'logger.txt'
        path.write_bytes(payload)
        read_formatted_log(path, read_log_format(fmt))


def test_one_input(data: bytes) -> None:
    if not data:
        return
    try:
        read_with(data[0] % 8, data[1:])
    except SysidError:
        pass  # a clear, named error is the expected outcome for malformed input


if __name__ == '__main__':
    os.environ.setdefault('VEHICLE_SYSID_MSG_DIR', str(Path(__file__).resolve().parents[1] / 'msg_defs' / 'vehicle_sysid_msgs' / 'msg'))
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()
