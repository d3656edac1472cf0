"""State estimation: the error-state EKF's math (`ekf`), its delayed-fusion scheduler
(`delayed`), the vehicle's own velocity with the barometer for the failsafe
(`world_velocity`) and the Drake system that runs them (`ekf_system`)."""
