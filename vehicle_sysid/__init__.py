"""vehicle_sysid: identification of an underwater vehicle's pitch-plane hydrodynamics."""

__version__ = '0.1.0'
