# The hostile-input corpus: each case is run as `vehicle-sysid ARGS -q` from this folder;
# it must end within 30 s with the exit code and, for errors, exactly one stderr line
# starting with the message (tests/test_cli.py::test_the_hostile_input_corpus).
- args: [fit, bom_missing_column.csv]
  exit: 1
  error: "ERROR: bom_missing_column.csv: missing column(s) depth (header has time, elevator, pitch)"
- args: [fit, text_in_number.csv]
  exit: 1
  error: "ERROR: text_in_number.csv: line 3: pitch is not a number: 'abc'"
- args: [fit, inf_pitch.csv]
  exit: 1
  error: "ERROR: inf_pitch.csv: line 3: pitch is 'inf'; write an empty cell for a missing measurement"
- args: [fit, degrees.csv]
  exit: 1
  error: "ERROR: degrees.csv: pitch 12.5 rad at row 1 (t = 0 s) is beyond +-3.142 rad; angles must be in radians"
- args: [fit, backwards_time.csv]
  exit: 1
  error: "ERROR: backwards_time.csv: time is not strictly increasing at row 2 (0.1 s then 0.05 s)"
- args: [fit, duplicate_column.csv]
  exit: 1
  error: "ERROR: duplicate_column.csv: column(s) given twice: pitch (columns 3, 5); keep one"
- args: [fit, empty.csv]
  exit: 1
  error: "ERROR: empty.csv: empty file (expected a header row with time, elevator, pitch, depth)"
- args: [fit, header_only.csv]
  exit: 1
  error: "ERROR: header_only.csv: no data rows after the header"
- args: [fit, not_utf8.csv]
  exit: 1
  error: "ERROR: not_utf8.csv: not UTF-8 text"
- args: [fit, nan_time.csv]
  exit: 1
  error: "ERROR: nan_time.csv: line 2: time is 'nan'"
- args: [fit, valid.csv, --vehicle, alias_bomb_vehicle.yaml]
  exit: 1
  error: "ERROR: alias_bomb_vehicle.yaml: not valid YAML at line 2: YAML aliases (*a) are not accepted"
- args: [fit, valid.csv, --init, huge_integer_init.yaml]
  exit: 1
  error: "ERROR: huge_integer_init.yaml: not valid YAML at line 1: integer of 400 digits is out of range"
- args: [fit, too_few_fields.txt, --format, format_bad_delimiter.yaml]
  exit: 1
  error: "ERROR: format_bad_delimiter.yaml: delimiter must be one of ',', ';', 'tab', 'whitespace', got '|'"
- args: [fit, too_few_fields.txt, --format, format_whitespace.yaml]
  exit: 1
  error: "ERROR: too_few_fields.txt: line 1 has 3 fields; column 4 (depth) is beyond it (wrong delimiter?)"
- args: [fit, alias_bomb_bag]
  exit: 1
  error: "ERROR: alias_bomb_bag/metadata.yaml: not a rosbag2 metadata file"
# a gap of 10^6 s between two pieces of a log: fitted as separate segments, not integrated across
- args: [fit, huge_gap.csv, --init, "true", --free, "M_q,M_de"]
  exit: 0
