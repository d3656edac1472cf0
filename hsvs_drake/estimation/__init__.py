"""State feedback for the controllers: the true relative state (later: vision and EKF)."""

from hsvs_drake.estimation.truth import TruthFeedback, add_truth_feedback, truth_feedback_matrix

__all__ = ["TruthFeedback", "add_truth_feedback", "truth_feedback_matrix"]
