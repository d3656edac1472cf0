"""What the vehicle senses: the camera (its model, the renderer, the system, calibration
files), the IMU, the barometer, and the truth sampler of `feedback: truth`."""
