"""Schema of the vision chain: LED detector (eq 1-3), PnP (eq 4), smoothing (eq 5)
and the latencies between capture and the flight controller."""

import dataclasses as dc

from hsvs_drake.config.rules import NONNEGATIVE, POSITIVE, between, checked, integer, one_of

YAW_FILTERS = ("average", "none")
SMOOTHING_FILTERS = ("moving_average", "low_pass", "none")


@dc.dataclass
class VisionConfig:
    """LED detector (eq 1-3), PnP (eq 4), smoothing (eq 5) and latencies."""

    bright_threshold_dn: float = checked(40.0, POSITIVE)  # DN, pre-screen for LED pixels
    # px, odd: an even block shifts the response half a pixel
    harris_block_size: int = checked(3, one_of(3, 5, 7))
    harris_aperture: int = checked(3, one_of(3, 5, 7))  # px, Sobel aperture
    harris_k: float = checked(0.04, POSITIVE)  # -, eq 1
    # -, of the strongest response in a section
    harris_relative_threshold: float = checked(0.01, between(0.0, 1.0, "()"))
    window_half_px: int = checked(6, integer(1, 100, "pixel count"))  # px, centroid window half-size
    tracking: bool = True  # search windows around the previous points; full frame when lost
    tracking_window_half_px: int = checked(16, integer(2, 500, "pixel count"))  # px
    max_bright_pixels: int = checked(5000, integer(4, 10_000_000, "pixel count"))  # more: glare, reject
    reprojection_rms_max_px: float = checked(
        1.5, POSITIVE
    )  # px, PnP residual above which a frame is rejected
    # "moving_average" (eq 5, the paper's), "low_pass" (first order) or "none".
    smoothing: str = checked("moving_average", one_of(*SMOOTHING_FILTERS))
    moving_average_order: int = checked(
        7, integer(0, 100, "filter order")
    )  # m of eq 5 (averages m + 1 samples)
    # Hz, cutoff of the low-pass; 15 Hz lags like the m = 7 average at 350 Hz (about 10 ms).
    low_pass_cutoff_hz: float = checked(15.0, POSITIVE)
    yaw_filter: str = checked(
        "average", one_of(*YAW_FILTERS)
    )  # "average": yaw smoothed like position; "none"
    processing_delay_s: float = checked(0.0005, NONNEGATIVE)  # s, capture to estimate; must be < 1/rate_hz
    # s, estimator to flight controller (1 ms resolution; a delay line of 10 s at most)
    transport_delay_s: float = checked(0.0, between(0.0, 10.0))
    # Hz, bandwidth of the critically damped alpha-beta filter that gives `feedback: vision`
    # its velocity; set in Hz so it means the same at any rate.
    velocity_filter_hz: float = checked(4.0, POSITIVE)
