"""Vision poses out to a flight controller as MAVLink VISION_POSITION_ESTIMATE (pymavlink).

PX4 fuses external vision (EKF2_EV_CTRL) in a north-east-down world with a
front-right-down body: T (x towards the plate, z up) maps to x forward, y right, z down,
and B (FLU) to FRD. The pose is the vehicle in the target's frame, p_TB = -p_BT; its
covariance is eq 17's (pixel noise through PnP) for the position and the configured
vision sigmas for the angles. A HEARTBEAT goes out once a second of frame time.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # the message's covariance is a MAVLink 2 extension

# Axis flip between the z-up frames (T, B in FLU) and PX4's z-down ones (NED-like, FRD).
FLIP = np.diag([1.0, -1.0, -1.0])
HEARTBEAT_PERIOD_S = 1.0


def frd_position(p_TB: np.ndarray) -> np.ndarray:
    """The vehicle's position in T (m, z up) in PX4's z-down local frame.

    Parameters
    ----------
    p_TB : (3,) array_like
        Position of B in T, m.

    Returns
    -------
    (3,) ndarray
        [x, -y, -z], m.
    """
    return FLIP @ np.asarray(p_TB, dtype=float)


def frd_attitude(R_TB: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad, ZYX) of the FRD body in the z-down frame, from R_TB (FLU in T).

    Parameters
    ----------
    R_TB : (3, 3) ndarray
        Orientation of B (FLU) in T (z up).

    Returns
    -------
    (float, float, float)
        roll, pitch, yaw, rad (yaw is the negative of T's relative yaw).
    """
    R = FLIP @ np.asarray(R_TB, dtype=float) @ FLIP
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def pose_covariance(position_cov_T: np.ndarray | None, angle_sigma_rad: float) -> list[float]:
    """The 21 upper-triangle entries (row-major) of the 6×6 [x, y, z, roll, pitch, yaw]
    covariance PX4 reads, the position block turned into the z-down frame.

    Parameters
    ----------
    position_cov_T : (3, 3) ndarray or None
        Covariance of p_TB in T, m² (None: unknown, NaN as MAVLink asks).
    angle_sigma_rad : float
        Standard deviation of each angle, rad.

    Returns
    -------
    list of 21 floats
        Upper triangle of the covariance, m², m·rad, rad².
    """
    C = np.zeros((6, 6))
    if position_cov_T is None:
        C[0:3, 0:3] = np.nan
    else:
        C[0:3, 0:3] = FLIP @ position_cov_T @ FLIP
    C[3:6, 3:6] = np.eye(3) * angle_sigma_rad**2
    return [float(C[i, j]) for i in range(6) for j in range(i, 6)]


NETWORK_SCHEMES = ("udpout", "udpin", "udp", "udpbcast", "tcp", "tcpin")


def check_url(url: str) -> None:
    """Refuse a pymavlink URL that cannot be opened, before anything runs (pymavlink
    itself drops UDP send errors silently). Raises ValueError with one line.

    Parameters
    ----------
    url : str
        SCHEME:HOST:PORT (udpout, udpin, udp, udpbcast, tcp, tcpin) or a serial device
        path (e.g. /dev/ttyUSB0, optionally with ,BAUD).
    """
    import socket

    scheme, _, rest = url.partition(":")
    if scheme in NETWORK_SCHEMES:
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise ValueError(f"expected {scheme}:HOST:PORT with a port 1..65535")
        try:
            socket.getaddrinfo(host, int(port), proto=socket.IPPROTO_UDP if scheme.startswith("udp") else 0)
        except (OSError, UnicodeError) as e:
            raise ValueError(f"host {host!r} does not resolve ({e})") from None
        return
    device = url.split(",")[0]
    if not os.path.exists(device):
        raise ValueError(f"no such serial device {device!r} (or give {'/'.join(NETWORK_SCHEMES)}:HOST:PORT)")
    try:
        import serial  # noqa: F401  (pymavlink's serial transport)
    except ImportError:
        raise ValueError(
            "a serial link needs pyserial, which is not installed (.venv/bin/pip install pyserial)"
        ) from None


class MavlinkOut:
    """A MAVLink 2 connection that sends poses (and heartbeats) as the frames come."""

    def __init__(self, url: str, pace: bool = True):
        """Open `url` (pymavlink's: udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyUSB0,...).
        With `pace`, each pose waits for its frame time (a recording plays as live)."""
        from pymavlink import mavutil

        check_url(url)
        mavutil.set_dialect("common")
        self._mavlink = mavutil.mavlink
        self.connection = mavutil.mavlink_connection(
            url, source_system=1, source_component=self._mavlink.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
        )
        self._pace = pace
        self._start_wall: float | None = None
        self._start_frame = 0.0
        self._next_heartbeat = -math.inf
        self.url = url
        self.sent = 0  # VISION_POSITION_ESTIMATE messages handed to the link
        self.heard = 0  # MAVLink messages received from the other end

    def frame(self, time_s: float) -> None:
        """A frame captured at `time_s` (s) comes in, accepted or not: wait for its time
        (with pacing), sending the 1 Hz HEARTBEAT through the wait as it falls due, so a
        long target loss or a pause in the footage does not silence the link."""
        if self._start_wall is None:
            self._start_wall, self._start_frame = time.perf_counter(), time_s
        self._heartbeat(self._frame_now() if self._pace else time_s)
        while self._pace and self._frame_now() < time_s:
            time.sleep(max(0.0, min(time_s, self._next_heartbeat) - self._frame_now()))
            self._heartbeat(min(time_s, self._frame_now()))
        self._heartbeat(time_s)
        self._drain()

    def _frame_now(self) -> float:
        """The frame time the wall clock has reached since the first frame, s."""
        return self._start_frame + time.perf_counter() - self._start_wall

    def _heartbeat(self, time_s: float) -> None:
        if time_s >= self._next_heartbeat:
            self.connection.mav.heartbeat_send(
                self._mavlink.MAV_TYPE_ONBOARD_CONTROLLER, self._mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
            self._next_heartbeat = time_s + HEARTBEAT_PERIOD_S

    def _drain(self, limit: int = 100) -> None:
        """Read what the other end sent (without waiting): a UDP link learns from it that
        someone listens (`heard`), and `udpin` whom to send to."""
        for _ in range(limit):
            try:
                message = self.connection.recv_msg()
            except OSError:  # a closed TCP peer, a port the kernel says is closed
                return
            if message is None:
                return
            if message.get_type() != "BAD_DATA":
                self.heard += 1

    def delivery(self) -> str:
        """What can be said of the poses' delivery, for the summary line: how many were
        sent, and whether the other end was ever heard (UDP itself cannot tell whether
        anyone received them)."""
        self._drain()
        clients = getattr(self.connection, "clients", None)
        if getattr(self.connection, "udp_server", False) and not clients:
            return f"no MAVLink pose sent to {self.url}: nobody connected to it"
        heard = (
            f"{self.heard} MAVLink messages came back"
            if self.heard
            else "nothing came back, and UDP cannot tell whether anyone received them"
            if self.url.startswith("udp")
            else "nothing came back"
        )
        return f"{self.sent} MAVLink poses sent to {self.url} ({heard})"

    def send(self, time_s: float, p_TB: np.ndarray, R_TB: np.ndarray, covariance: list[float]) -> None:
        """One VISION_POSITION_ESTIMATE for the frame captured at `time_s` (s); `frame`
        has been called for it."""
        x, y, z = frd_position(p_TB)
        roll, pitch, yaw = frd_attitude(R_TB)
        self.connection.mav.vision_position_estimate_send(
            int(round(time_s * 1e6)), x, y, z, roll, pitch, yaw, covariance, 0
        )
        if not getattr(self.connection, "udp_server", False) or getattr(self.connection, "clients", None):
            self.sent += 1  # a udpin link with no client yet drops it

    def close(self) -> None:
        """Close the connection (the last messages are sent)."""
        self.connection.close()
