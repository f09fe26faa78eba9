"""The vehicle: the linear hover model, the actuators, the nonlinear 6-DOF model, trim, turbulence, uncertainty."""
