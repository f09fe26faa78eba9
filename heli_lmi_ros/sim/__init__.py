"""Runs in one process: the embedded closed loop, the nonlinear plant, campaigns, excitation flights."""
