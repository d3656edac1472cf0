"""What the vehicle senses: the camera (model, renderer, system), the IMU, the barometer,
and the truth sampler of `feedback: truth`."""
