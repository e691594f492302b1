# Measured pitch and depth (and optionally pitch rate) of the vehicle.
# Conventions: pitch nose-up positive; depth of the centre of buoyancy, positive down.
# A field that was not measured is NaN.
std_msgs/Header header
float64 pitch            # rad, nose-up positive
float64 depth            # m, positive down
float64 pitch_rate       # rad/s, nose-up positive; NaN when not measured
