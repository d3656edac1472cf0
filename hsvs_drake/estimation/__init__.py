"""State feedback for the controllers: the true relative state (`truth`), vision alone
(`vision_feedback`), and vision fused with the IMU in the EKF (`ekf`, `ekf_system`)."""

from hsvs_drake.estimation.truth import TruthFeedback, add_truth_feedback, truth_feedback_matrix

__all__ = ["TruthFeedback", "add_truth_feedback", "truth_feedback_matrix"]
