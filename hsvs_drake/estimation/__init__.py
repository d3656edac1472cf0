"""State estimation: the error-state EKF's math (`ekf`), its delayed-fusion scheduler and
the Drake system that runs it (`ekf_system`)."""
