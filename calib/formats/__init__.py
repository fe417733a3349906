"""One reader (and where there is one, a writer) per calibration file format; :mod:`calib.io` picks."""
