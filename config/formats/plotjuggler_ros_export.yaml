# A CSV exported from a bag of this package's topics by PlotJuggler ("Save data to CSV"):
# the time column is __time (s, the bag's clock) and each field is /topic/field.
# Rows are the union of all message times; a cell of a topic without a message at
# that time is empty (not measured), so only the elevator must be carried forward by
# the exporter ("fill empty cells with previous value" for /elevator_applied/angle).
delimiter: ','
header: true
columns:
  time: __time
  elevator: /elevator_applied/angle
  pitch: /pitch_depth/pitch
  depth: /pitch_depth/depth
units: {time: s, elevator: rad, pitch: rad, depth: m}
