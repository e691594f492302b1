# A small-AUV logger layout like the public Iver2 data sets: no header, whitespace
# separated, angles in degrees, two elevator (stern plane) columns averaged, 999 for
# "not available", depth quantised to 0.1 m, and surface intervals before and after the
# dive (different physics: not fitted). Column numbers are this example's; check yours.
delimiter: whitespace
header: false
columns:
  time: 1
  depth: 4
  pitch: 6
  speed: 11
  elevator: [16, 17]
units: {time: s, elevator: deg, pitch: deg, depth: m, speed: m/s}
missing: [999]
resolution: {depth: 0.1}
submerged: {depth: 0.5, min_duration: 5.0}
