"""Training: features, cross-validation, the choices of weights and tau, and calibration."""
