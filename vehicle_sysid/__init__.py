"""vehicle_sysid: identification of an underwater vehicle's pitch-plane hydrodynamics."""

import os

# Our linear algebra is small (a few thousand rows by a few dozen columns): BLAS threads
# only add overhead, and when the other core is busy (a ROS node, a second fit, CI) an
# OpenBLAS thread pool waits for it -- a 1240x40 lstsq measured 2.6 ms on one thread and
# 360 ms on two with the other core loaded.  Applies only when numpy is imported after
# this package and the user has not chosen a thread count.
for _variable in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_variable, '1')
del _variable

__version__ = '0.1.0'
