# Residual diagnosis of one window by vehicle_sysid (vehicle_sysid.core.diagnosis):
# the window's residual is tested for whiteness; if it is not white, effects of the
# library are added one by one while significant (likelihood ratio, Bonferroni, BIC).
std_msgs/Header header               # stamp: when the diagnosis was made
builtin_interfaces/Time window_start
builtin_interfaces/Time window_end
string verdict                       # "adequate", "explained", "unexplained", or "failed" (see message)
string[] effects                     # effects found significant, in the order chosen
string[] parameter_names             # their parameters (units: vehicle_sysid.core.effects)
float64[] parameter_values
float64[] parameter_standard_errors
float64 cost_before                  # Eq. (8) with noise weights, base model
float64 cost_after                   # ... with the effects added
float64 rms_pitch_before             # rad
float64 rms_pitch_after
float64 rms_depth_before             # m
float64 rms_depth_after
float64 whiteness_p_pitch_before     # Ljung-Box p-value of the residual
float64 whiteness_p_pitch_after
float64 whiteness_p_depth_before
float64 whiteness_p_depth_after
string[] candidate_names             # first-round evidence for every candidate
float64[] candidate_statistics       # likelihood-ratio statistic
float64[] candidate_p_values
string message                       # why no diagnosis was made, when verdict is "failed"
