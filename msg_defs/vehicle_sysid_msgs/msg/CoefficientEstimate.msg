# Hydrodynamic coefficients fitted to one window of data by vehicle_sysid.
# Coefficients are nondimensional as in the seed paper (Eq. 4); effect parameters carry
# their own units (see vehicle_sysid.core.effects).
std_msgs/Header header               # stamp: when the estimate was made
string model                         # e.g. "pitch_plane/coefficients"
string[] names                       # parameter names, e.g. Z_wdot ... M_de
float64[] values
float64[] standard_errors            # 0 for fixed parameters; inf when undetermined
float64 cost_initial                 # Eq. (8) at the starting values
float64 cost                         # Eq. (8) at the fit
uint32 iterations
bool converged
string message                       # why the iteration stopped, or why nothing was fitted
float64 fit_percent_pitch            # MATLAB compare-style fit, %
float64 fit_percent_depth
builtin_interfaces/Time window_start
builtin_interfaces/Time window_end
uint32 samples_used
