"""Prediction model of the MPC: the paper's eq. (12)-(16) on the Newton-Euler plant.

State ``x = [x, y, phi, vx, vy, vphi]`` (pose in the world frame and the wheel-driven world
velocity ``v``), input ``u = tau - Fc(w)`` (eq. 12: the torques with the Coulomb friction
removed; the controller adds ``Fc_hat(w)`` back as a feed-forward). The continuous model is
(docs/design.md §2; the physics lives in :mod:`plant_fmu.reference`, imported, not copied)::

    p_dot = v + R(phi) f_hat
    v_dot = Mq^-1 (1/r) F(phi)^T (u - D_theta F(phi) v / r) - c vphi [vy, -vx, 0]

with ``Mq`` the constant generalized mass matrix, ``F(phi)`` the wheel matrix of eq. (11),
``c`` the gyroscopic coefficient (``(4Jw/r^2) / (m + 4Jw/r^2)`` for Newton-Euler, 1 for the
paper's eq. 10, selected by ``RobotParams.model_variant``) and ``f_hat`` the body-frame
velocity-disturbance estimate of an observer (eq. 23-31), held constant over the horizon.

Linearization (eq. 13) follows the paper's *frozen* form: ``phi`` and ``vphi`` are frozen at
the trigger instant, which makes the model linear (``x_dot = A x + B u``, no affine term) and
exact at the linearization point: ``A x0 + B u = f(x0, u)`` for every ``u``.  Discretization
is either the paper's forward Euler (eq. 16) or an exact zero-order hold of the frozen model.
"""

from __future__ import annotations

import cmath

import numpy as np
import scipy.linalg

try:  # scipy's own Pade steps of expm (docs/design.md §4.1); expm itself if they moved
    from scipy.linalg._matfuncs_expm import pade_UV_calc, pick_pade_structure
except ImportError:  # pragma: no cover - depends on the installed scipy
    pade_UV_calc = pick_pade_structure = None

from plant_fmu.reference import (
    RobotParams,
    gyro_coefficient,
    mass_matrix,
    rotation,
    velocity_derivative,
    wheel_matrix,
)

N_X = 6
"""Number of prediction-model states ``[x, y, phi, vx, vy, vphi]``."""
N_U = 4
"""Number of inputs ``u = tau - Fc(w)``, one per wheel."""

DISCRETIZATIONS = ("euler", "zoh")
"""Accepted values of ``method`` in :func:`discretize`."""
MODEL_DISCRETIZATIONS = (*DISCRETIZATIONS, "zoh-closed")
"""Accepted values of ``method`` in :class:`DiscreteModel` (``controller.discretization``)."""

# S v = [vy, -vx, 0]: the gyroscopic direction of docs/design.md §2 (F^T Fdot = 4 vphi S).
_GYRO_S = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def input_matrix(phi: float, p: RobotParams) -> np.ndarray:
    """Velocity block of B in eq. (13): ``Mq^-1 F(phi)^T / r``, 3x4.

    Maps the four wheel inputs ``u`` [N m] to the world-frame acceleration ``v_dot``. It is the
    Newton-Euler equivalent of the paper's ``r F+(phi) M^-1`` (they agree exactly,
    docs/design.md §2.2).
    """
    return _input_matrix(phi, p, np.diag(mass_matrix(p))[:, None])


def _input_matrix(phi: float, p: RobotParams, mass: np.ndarray) -> np.ndarray:
    """:func:`input_matrix` with ``mass = diag(Mq)[:, None]`` given (3, 1)."""
    return (wheel_matrix(phi, p.a).T / p.r) / mass


def viscous_matrix(p: RobotParams) -> np.ndarray:
    """Viscous block ``Mq^-1 D_theta F^T F / r^2`` of eq. (13), 3x3 and constant.

    ``F(phi)^T F(phi) = diag(4, 4, 4 a^2)`` does not depend on ``phi`` (``F = F0 R(phi)^T`` and
    ``F0^T F0`` is diagonal with equal translational entries), so this block, the paper's
    ``D_theta F+ M^-1 F``, is the same at every trigger.
    """
    F = wheel_matrix(0.0, p.a)
    return p.D_theta * (F.T @ F) / p.r**2 / np.diag(mass_matrix(p))[:, None]


def linearize(x: np.ndarray, p: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time matrices A (6x6) and B (6x4) of eq. (12)-(13) at the state ``x``.

    ``A = [[0, E], [0, -(c vphi0 S + V)]]`` and ``B = [[0], [Mq^-1 F(phi0)^T / r]]`` with
    ``E`` the 3x3 identity (pose rate = velocity), ``V`` the constant viscous block of
    :func:`viscous_matrix`, ``S v = [vy, -vx, 0]`` and ``c`` the gyroscopic coefficient.

    Form of the gyroscopic term: the paper's *frozen-vphi* form, not the exact Jacobian.
    ``-c vphi S v`` is written as ``-(c vphi0 S) v`` with ``vphi0 = x[5]``, so ``A x`` is
    linear in ``x``, no affine term is needed, and the model is exact at the trigger state
    (``A x0 + B u`` equals the nonlinear ``x_dot``). The exact Jacobian would add the column
    ``-c S v0`` on ``vphi`` and need the affine term ``+c vphi0 S v0``; the difference is of
    order ``c |v| |vphi - vphi0|``, below 1e-3 m/s^2 for the paper's trajectories (c = 0.29,
    |v| < 0.4 m/s, vphi changing by < 0.01 rad/s over a 0.5 s horizon). ``phi`` is frozen in
    ``B`` (the paper's LTV model); ``x[0:2]`` and ``x[3:5]`` do not enter A or B.

    Parameters
    ----------
    x : numpy.ndarray
        (6,) state ``[x, y, phi, vx, vy, vphi]`` at the trigger instant.
    p : RobotParams
        The controller's model (``model_variant`` selects Newton-Euler or eq. 10 through
        ``c``).

    Returns
    -------
    A, B : numpy.ndarray
        (6, 6) and (6, 4).
    """
    x = np.asarray(x, dtype=float)
    if x.shape != (N_X,):
        raise ValueError(f"linearize: x must have shape (6,), got {x.shape}")
    phi, vphi = float(x[2]), float(x[5])
    A = np.zeros((N_X, N_X))
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 3:6] = -(gyro_coefficient(p) * vphi * _GYRO_S + viscous_matrix(p))
    B = np.zeros((N_X, N_U))
    B[3:6, :] = input_matrix(phi, p)
    return A, B


def discretize(
    A: np.ndarray, B: np.ndarray, T: float, method: str = "zoh"
) -> tuple[np.ndarray, np.ndarray]:
    """Discrete-time matrices ``(G, H)`` of eq. (15), ``x_{k+1} = G x_k + H u_k``.

    Parameters
    ----------
    A, B : numpy.ndarray
        (n, n) and (n, m) continuous-time matrices.
    T : float
        Sampling time [s], > 0.
    method : {"zoh", "euler"}
        ``"euler"``: the paper's eq. (16), ``G = E + T A``, ``H = T B`` (E: identity);
        ``"zoh"``: exact zero-order hold of the frozen model, ``G = exp(A T)``,
        ``H = int_0^T exp(A s) ds B``, as the blocks of ``expm(T [[A, B], [0, 0]])``
        (scipy): what python-control's ``c2d`` computes, bit for bit (tests/test_mpc.py),
        without its system objects (``bench/bench_mpc_solve.py`` measures both).

    Returns
    -------
    G, H : numpy.ndarray
        (n, n) and (n, m).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if not (np.isfinite(T) and T > 0.0):
        raise ValueError(f"discretize: T must be a positive finite number, got {T!r}")
    n, m = B.shape
    if method == "euler":
        return np.eye(n) + T * A, T * B
    if method == "zoh":
        M = np.zeros((n + m, n + m))
        M[:n, :n], M[:n, n:] = A, B
        E = scipy.linalg.expm(T * M)
        return E[:n, :n], E[:n, n:]
    raise ValueError(f"discretize: unknown method {method!r}; allowed: {DISCRETIZATIONS}")


def _phi_functions(z: complex, T: float) -> tuple[complex, complex, complex]:
    """``(exp(z), T phi1(z), T^2 phi2(z))`` with ``phi1(z) = (e^z - 1)/z`` and
    ``phi2(z) = (e^z - 1 - z)/z^2`` (their Taylor series near 0, where both cancel)."""
    e = cmath.exp(z)
    if abs(z) < 0.1:  # series to z^8: truncation below 1e-15 relative
        term, p1, p2 = 1.0 + 0j, 0j, 0j
        for k in range(9):
            p1 += term / (k + 1)
            p2 += term / ((k + 1) * (k + 2))
            term *= z / (k + 1)
        return e, T * p1, T * T * p2
    return e, T * (e - 1.0) / z, T * T * (e - 1.0 - z) / (z * z)


class DiscreteModel:
    """``(G, H)`` of eq. (15) at a trigger state, with the model's constants computed once
    (docs/design.md §4.1).

    ``"euler"`` and ``"zoh"``: ``discretize(*linearize(x0, p), T, method)`` bit for bit
    (tests/test_mpc.py), with ``A`` and ``B`` assembled from cached blocks (``"zoh"``: scipy's
    Pade steps of ``expm`` called directly, :meth:`_zoh`). ``"zoh-closed"``:
    the exact ZOH in closed form, equal to ``"zoh"`` to rounding (docs/design.md §4.1),
    without a matrix exponential. The matrices depend on ``phi0`` and ``vphi0`` only:

    * ``B(phi) = [[0], [R(phi) B0]]`` with ``B0 = Mq^-1 F0^T / r`` (``Mq`` has equal
      translational entries, so ``Mq^-1`` commutes with ``R(phi)``);
    * the velocity block ``-M`` of ``A`` acts on ``vx + i vy`` as multiplication by
      ``-mu = -(V_xx - i c vphi0)`` and on ``vphi`` by ``-V_phiphi``, so the ZOH is
      ``G = [[E, Phi1], [0, exp(-M T)]]``, ``H = [[Phi2 B_v], [Phi1 B_v]]`` with
      ``Phi1 = int_0^T exp(-M s) ds = T phi1(-mu T)`` and
      ``Phi2 = int_0^T Phi1(s) ds = T^2 phi2(-mu T)`` per channel;
    * per call only the planar channel is evaluated (the yaw channel is constant) and
      ``R(phi) B0`` is the complex product ``e^{i phi} (B0_x + i B0_y)``, written into
      copies of cached matrices.

    ``"zoh-closed"`` is not the default: rounding-level differences in the first torques
    change SMO-HETMPC's run through the switching term ``K3 sgn(s)`` of eq. (28) at
    ``s ~ 0``, and with it the DAQP path would not reproduce the reference path's Table 1
    (docs/design.md §4.2a).

    Parameters
    ----------
    p : RobotParams
        The controller's model.
    T : float
        Sampling time [s], > 0.
    method : {"zoh", "euler", "zoh-closed"}
        See above.
    """

    def __init__(self, p: RobotParams, T: float, method: str = "zoh") -> None:
        if method not in MODEL_DISCRETIZATIONS:
            raise ValueError(f"DiscreteModel: unknown method {method!r}; "
                             f"allowed: {MODEL_DISCRETIZATIONS}")
        self.p = p
        self.T = float(T)
        self.method = method
        self._viscous = viscous_matrix(p)
        self._c = gyro_coefficient(p)
        self._mass = np.diag(mass_matrix(p))[:, None]
        self._augmented0 = np.zeros((N_X + N_U, N_X + N_U))
        self._augmented0[:N_X, :N_X] = self.T * self.linearized(0.0, 0.0)[0]
        v = np.diag(self._viscous)  # V is diagonal (viscous_matrix)
        self._v_xy = float(v[0])
        b0 = input_matrix(0.0, p)
        # "zoh-closed": the yaw channel is constant; the planar one acts on vx + i vy
        e3, p13, p23 = (z.real for z in _phi_functions(complex(-float(v[2]) * self.T), self.T))
        self._z0 = b0[0] + 1j * b0[1]
        self._z0_wheels = self._z0.tolist()
        self._g0 = np.eye(N_X)
        self._g0[2, 5], self._g0[5, 5] = p13, e3
        self._h0 = np.zeros((N_X, N_U))
        self._h0[2], self._h0[5] = p23 * b0[2], p13 * b0[2]

    def closed_form_constants(self) -> tuple[float, float, np.ndarray, np.ndarray, np.ndarray]:
        """The constants of ``"zoh-closed"`` (above), for its compiled copy
        (``controller/parameters.c``, tested against :meth:`__call__`); the kernel's
        ``"euler"`` uses ``c`` and ``z0`` too, with its own ``G0, H0`` (``G, H`` at 0).

        Returns
        -------
        v_xy, c : float
            ``V_xx`` (the planar viscous rate) and the gyroscopic coefficient.
        G0, H0 : numpy.ndarray
            (6, 6) and (6, 4): G and H with the yaw channel set, the planar entries not.
        z0 : numpy.ndarray
            (4,) complex, ``B0_x + i B0_y`` per wheel.
        """
        return self._v_xy, self._c, self._g0, self._h0, self._z0

    def linearized(self, phi: float, vphi: float) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` of :func:`linearize` at heading ``phi`` and yaw rate ``vphi``."""
        A = np.zeros((N_X, N_X))
        A[0:3, 3:6] = np.eye(3)
        A[3:6, 3:6] = self._velocity_block(vphi)
        B = np.zeros((N_X, N_U))
        B[3:6, :] = _input_matrix(phi, self.p, self._mass)
        return A, B

    def _velocity_block(self, vphi: float) -> np.ndarray:
        """``A[3:6, 3:6] = -(c vphi S + V)`` of eq. (13), (3, 3)."""
        return -(self._c * vphi * _GYRO_S + self._viscous)

    def _zoh(self, phi: float, vphi: float) -> tuple[np.ndarray, np.ndarray]:
        """``"zoh"``: :func:`discretize`'s ``expm(T [[A, B], [0, 0]])`` bit for bit.

        The augmented matrix is not triangular when its entry ``T A[4, 3] = T c vphi`` is not
        zero; there scipy's ``expm`` is its Pade steps (``pick_pade_structure``,
        ``pade_UV_calc``: choose the order and scaling, evaluate, then square), called here
        on the same work array without ``expm``'s per-call checks (tests/test_mpc.py compares
        every case bit for bit).
        Triangular matrices take ``expm``'s own triangular branch.
        """
        work = np.empty((5, N_X + N_U, N_X + N_U))  # expm's layout: the matrix, then its powers
        tm = work[0]
        tm[:] = self._augmented0  # T [[A, B], [0, 0]] at vphi = 0 without B
        tm[3:6, 3:6] = self.T * self._velocity_block(vphi)
        tm[3:6, N_X:] = self.T * _input_matrix(phi, self.p, self._mass)
        if pick_pade_structure is None or tm[4, 3] == 0.0:
            E = scipy.linalg.expm(tm)
        else:
            order, squarings = pick_pade_structure(work)
            info = pade_UV_calc(work, order) if order >= 0 else order
            if info != 0:  # what expm raises: a failed allocation, or a LAPACK error
                error = MemoryError if order < 0 or info <= -11 else RuntimeError
                raise error(f"DiscreteModel: scipy's matrix exponential failed "
                            f"(error code {info})")
            E = work[0]
            for _ in range(squarings):
                E = E @ E
        return E[:N_X, :N_X], E[:N_X, N_X:]

    def __call__(self, phi: float, vphi: float) -> tuple[np.ndarray, np.ndarray]:
        """``(G, H)``, (6, 6) and (6, 4), at heading ``phi`` and yaw rate ``vphi``."""
        if self.method == "zoh":
            return self._zoh(phi, vphi)
        if self.method != "zoh-closed":
            return discretize(*self.linearized(phi, vphi), self.T, self.method)
        T = self.T
        e, p1, p2 = _phi_functions(complex(-self._v_xy * T, self._c * vphi * T), T)
        turn = cmath.exp(1j * phi)  # R(phi) on vx + i vy
        G = self._g0.copy()
        G[0, 3], G[0, 4], G[1, 3], G[1, 4] = p1.real, -p1.imag, p1.imag, p1.real
        G[3, 3], G[3, 4], G[4, 3], G[4, 4] = e.real, -e.imag, e.imag, e.real
        H = self._h0.copy()
        # per wheel in Python's complex arithmetic, as the kernel does it: numpy's complex
        # multiply fuses multiply-adds where the CPU has them, which changes the last bit
        a2, a1 = p2 * turn, p1 * turn
        for w, z0 in enumerate(self._z0_wheels):
            h2, h1 = a2 * z0, a1 * z0
            H[0, w], H[1, w], H[3, w], H[4, w] = h2.real, h2.imag, h1.real, h1.imag
        return G, H


def disturbance_offset(phi: float, f_hat: np.ndarray | None, T: float) -> np.ndarray:
    """Known additive term ``d`` (6,) of ``x_{k+1} = G x_k + H u_k + d``.

    ``d = [T R(phi) f_hat, 0, 0, 0]``: the body-frame disturbance estimate (eq. 23-24) moves
    the pose only (docs/design.md §4, ``p_{k+1} = p_k + T (v_k + R f_hat)``). ``phi`` is
    frozen at the trigger instant like in ``B``. For ``"euler"`` this is eq. (16) applied to
    ``p_dot = v + R f_hat``; for ``"zoh"`` it is also exact for the frozen model, because the
    pose columns of ``A`` are zero: ``int_0^T exp(A s) ds`` acts as ``T E`` on the pose rows
    of a pose-only input.

    Parameters
    ----------
    phi : float
        Heading at the trigger instant [rad].
    f_hat : numpy.ndarray or None
        (3,) body-frame disturbance estimate; None means no disturbance.
    T : float
        Sampling time [s].

    Returns
    -------
    numpy.ndarray
        (6,) ``d``.
    """
    d = np.zeros(N_X)
    if f_hat is not None:
        d[0:3] = T * (rotation(phi) @ np.asarray(f_hat, dtype=float))
    return d


def model_derivative(
    x: np.ndarray, u: np.ndarray, p: RobotParams, f_hat: np.ndarray | None = None
) -> np.ndarray:
    """Nonlinear prediction model ``x_dot = f(x, u)`` in the input ``u = tau - Fc`` (eq. 12).

    The plant of :mod:`plant_fmu.reference` driven with a perfect friction feed-forward,
    ``tau = u + Fc(w)``, plus the pose disturbance ``R(phi) f_hat``. Useful to check the
    linearization; the MPC itself only uses :func:`linearize`.

    Parameters
    ----------
    x : numpy.ndarray
        (6,) state ``[x, y, phi, vx, vy, vphi]``.
    u : numpy.ndarray
        (4,) input [N m].
    p : RobotParams
        The model's parameters.
    f_hat : numpy.ndarray, optional
        (3,) body-frame disturbance.

    Returns
    -------
    numpy.ndarray
        (6,) ``x_dot``.
    """
    x = np.asarray(x, dtype=float)
    w = wheel_matrix(x[2], p.a) @ x[3:6] / p.r
    out = np.empty(N_X)
    out[0:3] = x[3:6]
    if f_hat is not None:
        out[0:3] += rotation(x[2]) @ np.asarray(f_hat, dtype=float)
    tau = np.asarray(u, dtype=float) + p.friction.feedforward(w)
    out[3:6] = velocity_derivative(x[2], x[3:6], tau, p)
    return out
