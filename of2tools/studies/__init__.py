"""Many trials: sweep parameters and designs, sweeps on Ray, sensitivity, calibration of the twin."""
