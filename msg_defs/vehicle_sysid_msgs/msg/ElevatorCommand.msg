# Elevator (stern-plane) command.
# Sign convention: positive angle produces a nose-down pitching moment on the seed
# torpedo (M_de < 0), i.e. the vehicle dives.
std_msgs/Header header
float64 angle            # rad
