"""The controllers' state feedback: vision alone (`vision_feedback`), vision with the EKF
(`vision_ekf_feedback`), and the target-lost rule both share. The true relative state
(`feedback: truth`) is a sensor: `hsvs_drake.sensors.truth`."""
