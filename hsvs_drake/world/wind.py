"""Wind at the vehicle and the airframe drag through which it acts.

Turbulence follows the Dryden forms of MIL-HDBK-1797 for a hovering vehicle: the
correlation time T = L/V is given directly (with no airspeed there is no V to divide
by), and the shaping filters driven by unit white noise are

    H_u(s) = σ_u √(2T) / (1 + T s)                     (first order, along the mean wind)
    H_v(s) = σ_v √T (1 + √3 T s) / (1 + T s)²          (second order, lateral)
    H_w(s) = σ_w √T (1 + √3 T s) / (1 + T s)²          (second order, vertical)

each with variance σ². They are discretised exactly (the stochastic ZOH-free form:
x_{k+1} = Φ x_k + w_k, w_k ~ N(0, Q_d) from Van Loan's method) and built from Drake's
C++ blocks: a `RandomSource` of unit Gaussian samples, a discrete `LinearSystem`, the
mean wind added by an `Adder`. The random source and the filter's stationary initial
state are seeded from the Context (`WindField.set_seed`).

Drag (`drag_force_W`): rotor drag linear in the air velocity in the rotor plane,
F = -m R D Rᵀ v_rel with D = diag(d_x, d_y, 0) (the blade-flapping / induced-drag model
of Faessler, Franchi & Scaramuzza, RA-L 2018), and quadratic body drag
F = -½ ρ C_d A |v_rel| v_rel; v_rel = v_WB - wind_W.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.systems.framework import BasicVector, Context, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, ConstantVectorSource, LinearSystem, RandomSource

from hsvs_drake.config import VehicleConfig, WindConfig
from hsvs_drake.geometry.frames import quat_to_matrix, rot_z
from hsvs_drake.seeding import stream
from hsvs_drake.world.plant import PLANT_STATE_SIZE, STATE_Q_WB, STATE_V_WB

# The free body's generalized force: [torque (N·m, in W), force (N, in W)].
GENERALIZED_FORCE_SIZE = 6


def dryden_continuous(sigma: tuple[float, float, float], T: float) -> tuple[np.ndarray, ...]:
    """(A, B, C) of the three Dryden filters in series-free block form, driven by five
    unit white noises (one for u, two each for the second-order v and w realizations).

    Parameters
    ----------
    sigma : (3,) float
        Turbulence std [u, v, w], m/s.
    T : float
        Correlation time L/V, s.

    Returns
    -------
    A (5, 5), B (5, 3), C (3, 5) ndarrays
        Continuous state space with x = [x_u, x_v (2), x_w (2)] and y = [u, v, w] (m/s),
        for the three white inputs (unit two-sided PSD).
    """
    su, sv, sw = sigma
    A = np.zeros((5, 5))
    B = np.zeros((5, 3))
    C = np.zeros((3, 5))
    A[0, 0] = -1.0 / T
    B[0, 0] = 1.0
    C[0, 0] = su * math.sqrt(2.0 * T) / T
    # (1 + √3 T s)/(1 + T s)² in controllable form: x1' = x2, x2' = -x1/T² - 2 x2/T + n.
    for k, (i, s) in enumerate(((1, sv), (3, sw)), start=1):
        A[i, i + 1] = 1.0
        A[i + 1, i] = -1.0 / T**2
        A[i + 1, i + 1] = -2.0 / T
        B[i + 1, k] = 1.0
        C[k, i] = s * math.sqrt(T) / T**2
        C[k, i + 1] = s * math.sqrt(T) * math.sqrt(3.0) * T / T**2
    return A, B, C


def discretize_white(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of x' = A x + B n (n unit white noise) at step h: (Φ, Q_d)
    with x_{k+1} = Φ x_k + w_k, w_k ~ N(0, Q_d) (Van Loan, 1978).

    Parameters
    ----------
    A : (n, n) ndarray
        Continuous state matrix, 1/s.
    B : (n, m) ndarray
        Input matrix of the m unit white noises (unit two-sided PSD).
    h : float
        Step, s.

    Returns
    -------
    Phi : (n, n) ndarray
        State transition e^{A h}, dimensionless.
    Q_d : (n, n) ndarray
        Covariance of the discrete process noise w_k (symmetrised), in the state's units
        squared.
    """
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = B @ B.T
    M[n:, n:] = A.T
    E = scipy.linalg.expm(M * h)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


@dataclass
class WindModel:
    """The discrete turbulence filter and where its frame points."""

    Phi: np.ndarray  # (5, 5)
    L: np.ndarray  # (5, 5), Cholesky factor of Q_d: w_k = L n_k
    C_W: np.ndarray  # (3, 5), state to wind in W
    P_stationary: np.ndarray  # (5, 5), the filter state's stationary covariance
    period_s: float


def turbulence_axes_W(mean_W: np.ndarray) -> np.ndarray:
    """R_W,uvw: u along the horizontal mean wind (W's x if there is none), w up.

    Parameters
    ----------
    mean_W : (3,) array_like
        Mean wind in W, m/s (only its horizontal part sets the heading).

    Returns
    -------
    (3, 3) ndarray
        R_W,uvw, a pure yaw about W_z: its columns are the u, v, w axes expressed in W.
    """
    heading = math.atan2(mean_W[1], mean_W[0]) if math.hypot(mean_W[0], mean_W[1]) > 1e-9 else 0.0
    return rot_z(heading)


def wind_model(wind: WindConfig) -> WindModel:
    """The Dryden filter of a `WindConfig`, discretised at its rate.

    Parameters
    ----------
    wind : WindConfig
        Turbulence sigmas [u, v, w] (m/s), correlation time (s), mean wind (m/s, in W) and
        the filter's rate (Hz).

    Returns
    -------
    WindModel
        Phi (5, 5), L (5, 5) (Cholesky factor of Q_d), C_W (3, 5) (filter state to wind in
        W, m/s), the stationary covariance P_stationary (5, 5) and the period (s).
    """
    h = 1.0 / wind.rate_hz
    A, B, C = dryden_continuous(tuple(wind.turbulence_sigma_mps), wind.correlation_time_s)
    Phi, Qd = discretize_white(A, B, h)
    # Five unit noises drive the discrete filter: a 2-state channel's exact Q_d has rank 2,
    # so each second-order channel takes two.
    L = np.linalg.cholesky(Qd + 1e-18 * np.eye(5))
    P = scipy.linalg.solve_discrete_lyapunov(Phi, Qd)
    C_W = turbulence_axes_W(np.asarray(wind.mean_mps, float)) @ C
    return WindModel(Phi, L, C_W, 0.5 * (P + P.T), h)


class WindField(Diagram):
    """The wind at the vehicle: RandomSource → discrete Dryden LinearSystem → + mean, all
    C++ blocks (``wind_noise``, ``wind_turbulence``, ``wind_mean``, ``wind_sum``).

    .. pydrake_system::

        name: WindField
        output_ports:
        - wind_W

    ``wind_W`` is the wind at the vehicle, (3,) m/s, in W. `set_seed` seeds the white
    noise and draws the filter's start from its stationary distribution (so the run has
    no start-up transient), both from the seed.
    """

    def __init__(self, wind: WindConfig):
        super().__init__()
        self.model = wind_model(wind)
        b = DiagramBuilder()
        m = self.model
        self._noise = b.AddNamedSystem(
            "wind_noise", RandomSource(RandomDistribution.kGaussian, 5, m.period_s)
        )
        self._filter = b.AddNamedSystem(
            "wind_turbulence", LinearSystem(m.Phi, m.L, m.C_W, np.zeros((3, 5)), m.period_s)
        )
        mean = b.AddNamedSystem("wind_mean", ConstantVectorSource(np.asarray(wind.mean_mps, float)))
        total = b.AddNamedSystem("wind_sum", Adder(2, 3))
        b.Connect(self._noise.get_output_port(), self._filter.get_input_port())
        b.Connect(self._filter.get_output_port(), total.get_input_port(0))
        b.Connect(mean.get_output_port(), total.get_input_port(1))
        b.ExportOutput(total.get_output_port(), "wind_W")
        b.BuildInto(self)

    def set_seed(self, root_context: Context, seed: int) -> None:
        """Seed the noise (Drake's generator takes the seed modulo 2³²) and draw the
        filter's stationary start, in `root_context` (modified in place)."""
        noise_ctx = self._noise.GetMyMutableContextFromRoot(root_context)
        name = self.get_name()
        noise_seed = int(stream(seed, f"{name}/noise").integers(2**32))  # Drake's generator takes 32 bits
        self._noise.SetRandomContext(noise_ctx, RandomGenerator(noise_seed))
        rng = stream(seed, f"{name}/start")
        x0 = np.linalg.cholesky(self.model.P_stationary + 1e-18 * np.eye(5)) @ rng.standard_normal(5)
        self._filter.GetMyMutableContextFromRoot(root_context).SetDiscreteState(x0)


def drag_force_W(R_WB: np.ndarray, v_rel_W: np.ndarray, mass_kg: float, vehicle: VehicleConfig, rho: float):
    """Airframe drag (N, in W) for the body's velocity relative to the air `v_rel_W` (m/s):
    rotor drag -m R D Rᵀ v_rel (D = diag(d_x, d_y, 0), 1/s) plus body drag
    -½ ρ C_d A |v_rel| v_rel.

    Parameters
    ----------
    R_WB : (3, 3) ndarray
        Orientation of B in W.
    v_rel_W : (3,) ndarray
        Velocity of B relative to the air, v_WB - wind_W, expressed in W, m/s.
    mass_kg : float
        The true mass, kg.
    vehicle : VehicleConfig
        Rotor drag coefficients `rotor_drag_per_s` [d_x, d_y] (1/s) and the body drag area
        C_d A `body_drag_area_m2` (m²).
    rho : float
        Air density, kg/m³.

    Returns
    -------
    (3,) ndarray
        Drag force on B, expressed in W, N.
    """
    d_x, d_y = vehicle.rotor_drag_per_s
    v_B = R_WB.T @ v_rel_W
    rotor = -mass_kg * (R_WB @ np.array([d_x * v_B[0], d_y * v_B[1], 0.0]))
    body = -0.5 * rho * vehicle.body_drag_area_m2 * np.linalg.norm(v_rel_W) * v_rel_W
    return rotor + body


class AirframeDrag(LeafSystem):
    """Drag of the airframe in the wind, as a generalized force on the free body.

    .. pydrake_system::

        name: AirframeDrag
        input_ports:
        - plant_state
        - wind_W
        output_ports:
        - generalized_force

    ``wind_W`` is the air velocity at the vehicle (m/s, W); ``generalized_force`` is
    [torque (0), drag force (N)] in W at the centre of mass, for the plant's applied
    generalized force input. `mass_kg` is the true mass (the world, not the model).
    """

    def __init__(self, vehicle: VehicleConfig, mass_kg: float, air_density_kgm3: float):
        super().__init__()
        self._vehicle = vehicle
        self._mass = mass_kg
        self._rho = air_density_kgm3
        self._state = self.DeclareVectorInputPort("plant_state", PLANT_STATE_SIZE)
        self._wind = self.DeclareVectorInputPort("wind_W", 3)
        self.DeclareVectorOutputPort("generalized_force", BasicVector(GENERALIZED_FORCE_SIZE), self._calc)

    def _calc(self, context, output) -> None:
        x = self._state.Eval(context)
        v_rel = x[STATE_V_WB] - self._wind.Eval(context)
        force = drag_force_W(quat_to_matrix(x[STATE_Q_WB]), v_rel, self._mass, self._vehicle, self._rho)
        out = output.get_mutable_value()
        out[0:3] = 0.0
        out[3:6] = force
