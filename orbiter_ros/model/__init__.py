"""The functional core: pure numpy/numba, no ROS imports, usable from a notebook."""
