"""The plant's equations in numpy: the same physics as ``src/model.c``.

Used by the tests (to check the compiled FMU), by the controller's prediction model and by
identification. Conventions (DESIGN.md section 2):

* pose ``p = [x, y, phi]`` in the world frame;
* ``v = [vx, vy, vphi]``: the wheel-driven world velocity;
* wheel speeds ``w = F(phi) v / r`` (paper eq. 11);
* body-frame velocity disturbance ``f = [fx, fy, fw]`` (eq. 23-24) enters the pose only:
  ``p_dot = v + R(phi) f`` (R of eq. 3);
* Newton-Euler dynamics ``Mq vdot = (1/r) F^T (tau - D w - Fc(w)) - (Jw/r^2) F^T Fdot v``.

The full plant state is ``[x, y, phi, vx, vy, vphi, theta1, theta2, theta3, theta4]``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

N_STATES = 10


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the robot (DESIGN.md section 2 table gives the defaults).

    m: total mass [kg]; Jz: body yaw inertia [kg m^2]; Jw: wheel inertia incl. reflected
    motor inertia [kg m^2]; D_theta: viscous wheel friction [N m s/rad]; fc: Coulomb
    friction torque per wheel [N m]; r: wheel radius [m]; L, l: half wheel base and half
    track [m]; w_eps: speed scale of the smooth sign tanh(w / w_eps) [rad/s];
    model_variant: 0 Newton-Euler, 1 the paper's eq. (10).
    """

    m: float = 20.0
    Jz: float = 1.6
    Jw: float = 0.005
    D_theta: float = 0.02
    fc: tuple[float, float, float, float] = (0.10, 0.12, 0.09, 0.11)
    r: float = 0.05
    L: float = 0.35
    l: float = 0.25  # noqa: E741 - the paper's name
    w_eps: float = 0.01
    model_variant: int = 0

    @property
    def a(self) -> float:
        """Lever arm ``a = L + l`` of eq. (2) [m]."""
        return self.L + self.l

    def fmu_start_values(self) -> dict[str, float]:
        """The parameters under the FMU's variable names (DESIGN.md section 3)."""
        values: dict[str, Any] = asdict(self)
        fc = values.pop("fc")
        values.update({f"fc{i + 1}": float(c) for i, c in enumerate(fc)})
        return values

    @classmethod
    def from_fmu_names(cls, values: dict[str, float]) -> RobotParams:
        """Build from FMU variable names; names that are not parameters here are ignored."""
        base = cls()
        fc = tuple(float(values.get(f"fc{i + 1}", base.fc[i])) for i in range(4))
        kwargs = {k: values[k] for k in ("m", "Jz", "Jw", "D_theta", "r", "L", "l", "w_eps")
                  if k in values}
        if "model_variant" in values:
            kwargs["model_variant"] = int(values["model_variant"])
        return replace(base, fc=fc, **kwargs)


def rotation(phi: float) -> np.ndarray:
    """R(phi) of eq. (3): body frame to world frame, 3x3."""
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wheel_matrix(phi: float, a: float) -> np.ndarray:
    """F(phi) of eq. (11), 4x3: ``w = F(phi) v / r`` for the world velocity v.

    Equal to ``F0 R(phi)^T`` with ``F0 = [[1,-1,-a],[1,1,a],[1,1,-a],[1,-1,a]]``.
    """
    c, s = np.cos(phi), np.sin(phi)
    return np.array([
        [c + s, s - c, -a],
        [c - s, c + s, a],
        [c - s, c + s, -a],
        [c + s, s - c, a],
    ])


def body_jacobian(r: float, a: float) -> np.ndarray:
    """J_r of eq. (2), 3x4: body velocity from wheel speeds."""
    return (r / 4.0) * np.array([
        [1.0, 1.0, 1.0, 1.0],
        [-1.0, 1.0, 1.0, -1.0],
        [-1.0 / a, 1.0 / a, -1.0 / a, 1.0 / a],
    ])


def coulomb(w: np.ndarray, p: RobotParams) -> np.ndarray:
    """Smooth Coulomb friction ``fc_i tanh(w_i / w_eps)`` [N m]."""
    return np.asarray(p.fc) * np.tanh(np.asarray(w) / p.w_eps)


def mass_matrix(p: RobotParams) -> np.ndarray:
    """Mq = diag(m, m, Jz) + (Jw/r^2) F^T F (constant, DESIGN.md section 2)."""
    k = 4.0 * p.Jw / p.r**2
    return np.diag([p.m + k, p.m + k, p.Jz + k * p.a**2])


def gyro_coefficient(p: RobotParams) -> float:
    """Coefficient c of ``-c vphi [vy, -vx, 0]`` in vdot.

    Newton-Euler: ``(4Jw/r^2) / (m + 4Jw/r^2)``; the paper's eq. (10): 1.
    """
    if p.model_variant == 1:
        return 1.0
    k = 4.0 * p.Jw / p.r**2
    return k / (p.m + k)


def velocity_derivative(phi: float, v: np.ndarray, tau: np.ndarray, p: RobotParams) -> np.ndarray:
    """vdot of the wheel-driven world velocity (Newton-Euler, or eq. 10 for variant 1)."""
    F = wheel_matrix(phi, p.a)
    w = F @ v / p.r
    generalized = F.T @ (np.asarray(tau) - p.D_theta * w - coulomb(w, p)) / p.r
    gyro = gyro_coefficient(p) * v[2] * np.array([v[1], -v[0], 0.0])
    return generalized / np.diag(mass_matrix(p)) - gyro


def state_derivative(
    state: np.ndarray, tau: np.ndarray, f_body: np.ndarray, p: RobotParams
) -> np.ndarray:
    """Time derivative of the 10-element plant state for torques ``tau`` and disturbance f."""
    phi = state[2]
    v = state[3:6]
    out = np.empty(N_STATES)
    out[0:3] = v + rotation(phi) @ np.asarray(f_body)
    out[3:6] = velocity_derivative(phi, v, tau, p)
    out[6:10] = wheel_matrix(phi, p.a) @ v / p.r
    return out


def kinetic_energy(state: np.ndarray, p: RobotParams) -> float:
    """Kinetic energy of body and wheels, ``0.5 v^T Mq v`` (eq. 4 with eq. 11)."""
    v = np.asarray(state)[3:6]
    return 0.5 * float(v @ mass_matrix(p) @ v)


def simulate(
    p: RobotParams,
    times: np.ndarray,
    tau: np.ndarray,
    f_body: np.ndarray,
    state0: np.ndarray,
    rtol: float = 1e-11,
    atol: float = 1e-12,
) -> np.ndarray:
    """Integrate the plant with inputs held constant on each interval (zero-order hold).

    times: (N+1,) sample instants; tau: (N, 4) torques and f_body: (N, 3) disturbances held
    on ``[times[k], times[k+1])``; state0: (10,). Returns the states at ``times``, (N+1, 10).
    The integrator (DOP853) restarts at every interval so the input steps are resolved.
    """
    times = np.asarray(times, dtype=float)
    tau = np.asarray(tau, dtype=float)
    f_body = np.asarray(f_body, dtype=float)
    states = np.empty((len(times), N_STATES))
    states[0] = state0
    for k in range(len(times) - 1):
        sol = solve_ivp(
            lambda _t, s, k=k: state_derivative(s, tau[k], f_body[k], p),
            (times[k], times[k + 1]),
            states[k],
            method="DOP853",
            rtol=rtol,
            atol=atol,
        )
        if not sol.success:
            raise RuntimeError(f"reference integration failed at t={times[k]}: {sol.message}")
        states[k + 1] = sol.y[:, -1]
    return states
