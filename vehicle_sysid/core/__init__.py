"""Identification core: pure NumPy/SciPy, never imports rclpy."""
