# The package's own CSV log (what `vehicle-sysid simulate` writes and `fit LOG` reads
# without --format): header row, SI units, nose-up pitch and depth positive down.
delimiter: ','
header: true
columns: {time: time, elevator: elevator, pitch: pitch, depth: depth}
units: {time: s, elevator: rad, pitch: rad, depth: m}
