"""State feedback for the controllers: the true relative state (later: vision and EKF)."""

from hsvs_drake.estimation.truth import TruthFeedback

__all__ = ["TruthFeedback"]
