"""The plant's equations in numpy: the mirror of ``src/model.c`` (docs/design.md §2).

This module is the one place where the robot's physics is written in Python: the parameter
table (:data:`PARAMETERS`), the friction law (:class:`Friction`), the body-frame equations of
motion (:class:`BodyDynamics`) and the world-frame state derivative built from them. The
controller's prediction model, the observers, the regression and the output-error fit of
identification all use these functions; a test holds ``model.c`` and
``modelDescription.xml`` to the table and the compiled FMU to these equations.

Conventions: pose ``p = [x, y, phi]`` in the world frame; ``v = [vx, vy, vphi]`` the
wheel-driven world velocity; wheel speeds ``w = F(phi) v / r`` (eq. 11); the body-frame
velocity disturbance ``f = [fx, fy, fw]`` (eq. 23-24) enters the pose only,
``p_dot = v + R(phi) f``. The full plant state is
``[x, y, phi, vx, vy, vphi, theta1, theta2, theta3, theta4]``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Literal

import numpy as np
from scipy.integrate import solve_ivp

N_STATES = 10

Bound = Literal["positive", "nonnegative", "finite", "choice"]


@dataclass(frozen=True)
class Parameter:
    """One FMU parameter: the facts ``model.c``, ``modelDescription.xml``, the scenario's
    ``[plant]`` section and the identification report share.

    name: FMU variable name; unit: FMI unit string; default: start value; description: the
    FMU's description text; bound: what values are valid ("positive" > 0, "nonnegative"
    >= 0, "finite", "choice": one of ``choices``); identified: fitted by identification.
    """

    name: str
    unit: str
    default: float
    description: str
    bound: Bound = "finite"
    identified: bool = False
    choices: tuple[int, ...] = ()


#: Every parameter of the plant FMU, in the order of its model description.
PARAMETERS: tuple[Parameter, ...] = (
    Parameter("m", "kg", 20.0, "total mass of the robot (body and wheels)", "positive", True),
    Parameter("Jz", "kg.m2", 1.6, "yaw moment of inertia of the robot about its centre",
              "positive", True),
    Parameter("Jw", "kg.m2", 0.005, "wheel moment of inertia including reflected motor inertia",
              "nonnegative", True),
    Parameter("D_theta", "N.m.s/rad", 0.02,
              "viscous friction coefficient of each wheel (eq. 5, 8)", "nonnegative", True),
    *(Parameter(f"fc{i}", "N.m", fc, f"Coulomb friction torque of wheel {i} (eq. 7, smoothed "
                "with tanh)", "nonnegative", True)
      for i, fc in ((1, 0.10), (2, 0.12), (3, 0.09), (4, 0.11))),
    Parameter("r", "m", 0.05, "wheel radius", "positive"),
    Parameter("L", "m", 0.35, "longitudinal distance from the centre to the wheel axles "
              "(eq. 11)", "positive"),
    Parameter("l", "m", 0.25, "lateral distance from the centre to the wheels (eq. 11)",
              "positive"),
    Parameter("w_eps", "rad/s", 0.01, "wheel speed scale of the smooth sign tanh(w/w_eps) in "
              "the Coulomb friction", "positive"),
    Parameter("h_max", "s", 0.001, "maximum RK4 sub-step inside doStep", "positive"),
    Parameter("x0", "m", 0.0, "initial x position"),
    Parameter("y0", "m", 0.0, "initial y position"),
    Parameter("phi0", "rad", 0.0, "initial heading"),
    Parameter("vx0", "m/s", 0.0, "initial wheel-driven world velocity along x"),
    Parameter("vy0", "m/s", 0.0, "initial wheel-driven world velocity along y"),
    Parameter("vphi0", "rad/s", 0.0, "initial yaw rate"),
    Parameter("model_variant", "", 0, "0: Newton-Euler dynamics (docs/design.md section 2); "
              "1: the paper's eq. (10)", "choice", choices=(0, 1)),
)
PARAMETER = {p.name: p for p in PARAMETERS}
"""The parameter table by name."""
IDENTIFIED = tuple(p.name for p in PARAMETERS if p.identified)
"""The parameters identification fits, in report order."""


def _default(name: str) -> float:
    return PARAMETER[name].default


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the robot; defaults, units and meanings in :data:`PARAMETERS`.

    m: total mass [kg]; Jz: yaw inertia [kg m^2]; Jw: wheel inertia incl. reflected motor
    inertia [kg m^2]; D_theta: viscous wheel friction [N m s/rad]; fc: Coulomb friction
    torque per wheel [N m]; r: wheel radius [m]; L, l: half wheel base and half track [m];
    w_eps: speed scale of the smooth sign [rad/s]; model_variant: 0 Newton-Euler, 1 eq. (10).
    """

    m: float = _default("m")
    Jz: float = _default("Jz")
    Jw: float = _default("Jw")
    D_theta: float = _default("D_theta")
    fc: tuple[float, float, float, float] = tuple(_default(f"fc{i}") for i in range(1, 5))
    r: float = _default("r")
    L: float = _default("L")
    l: float = _default("l")  # noqa: E741 - the paper's name
    w_eps: float = _default("w_eps")
    model_variant: int = int(_default("model_variant"))

    @property
    def a(self) -> float:
        """Lever arm ``a = L + l`` of eq. (2) [m]."""
        return self.L + self.l

    @property
    def friction(self) -> Friction:
        """The wheel friction law with these parameters."""
        return Friction.from_values(self.values(), self.w_eps)

    def values(self) -> dict[str, float]:
        """The physical parameters by FMU variable name (``fc`` as ``fc1..fc4``)."""
        out: dict[str, float] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "fc":
                out.update({f"fc{i + 1}": float(c) for i, c in enumerate(value)})
            else:
                out[f.name] = value
        return out

    def fmu_start_values(self) -> dict[str, float]:
        """The parameters under the FMU's variable names (docs/design.md §3)."""
        return self.values()

    def with_values(self, values: dict[str, float]) -> RobotParams:
        """A copy with the FMU-named ``values`` replaced; names that are not physical
        parameters here (``h_max``, start states, ...) are ignored."""
        fc = tuple(float(values.get(f"fc{i + 1}", self.fc[i])) for i in range(4))
        names = {f.name for f in fields(self)} - {"fc", "model_variant"}
        kwargs = {k: float(values[k]) for k in names if k in values}
        if "model_variant" in values:
            kwargs["model_variant"] = int(values["model_variant"])
        return replace(self, fc=fc, **kwargs)

    @classmethod
    def from_fmu_names(cls, values: dict[str, float]) -> RobotParams:
        """Build from FMU variable names (defaults for the missing ones)."""
        return cls().with_values(values)


@dataclass(frozen=True)
class Friction:
    """Wheel friction torque ``D_theta w + fc tanh(w / w_eps)`` (eq. 5-8), per wheel.

    The law of ``model.c``: change both together (docs/design.md §2.3). The parameters may
    be arrays that broadcast against ``w`` (identification simulates batches of parameter
    sets). The viscous part is linear in ``w`` and carried by the controller's prediction
    model; the rest (:meth:`feedforward`) is what the controller compensates,
    ``tau = u + feedforward(w)`` (eq. 12).

    D_theta: viscous coefficient [N m s/rad]; fc: (4,) or (4, N) Coulomb torques [N m];
    w_eps: speed scale of the smooth sign [rad/s].
    """

    D_theta: float | np.ndarray
    fc: np.ndarray
    w_eps: float

    #: parameters of :meth:`feedforward`, in the order of :meth:`feedforward_regressors`.
    FEEDFORWARD_PARAMETERS = ("fc1", "fc2", "fc3", "fc4")

    @classmethod
    def from_values(cls, values: Mapping[str, float | np.ndarray], w_eps: float) -> Friction:
        """The law from parameters by FMU name (``D_theta``, ``fc1..fc4``); each a number or
        an array over a batch, ``fc`` then stacked to (4, N)."""
        fc = np.array([values[name] for name in cls.FEEDFORWARD_PARAMETERS], dtype=float)
        return cls(values["D_theta"], fc, w_eps)

    def feedforward(self, w: np.ndarray) -> np.ndarray:
        """The nonlinear (Coulomb) torque ``fc_i tanh(w_i / w_eps)`` [N m]."""
        return self.fc * np.tanh(np.asarray(w) / self.w_eps)

    def torque(self, w: np.ndarray) -> np.ndarray:
        """The whole friction torque of each wheel at speeds ``w`` [N m]."""
        return self.D_theta * np.asarray(w) + self.feedforward(w)

    def net(self, tau: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Wheel torque left after friction, ``tau - D_theta w - feedforward(w)``."""
        return tau - self.D_theta * w - self.feedforward(w)

    def slope_bound(self) -> float:
        """Largest ``d torque / d w`` (at ``w = 0``): the stiffness of the friction."""
        return float(np.max(self.D_theta) + np.max(self.fc) / self.w_eps)

    @staticmethod
    def feedforward_regressors(w: np.ndarray, w_eps: float) -> np.ndarray:
        """``d feedforward_i / d p_j`` for ``p`` in :attr:`FEEDFORWARD_PARAMETERS`.

        w: (..., 4) wheel speeds. Returns (..., 4, 4): wheel i, parameter j (the torque is
        linear in these parameters, so the regression of identification uses them as
        columns).
        """
        s = np.tanh(np.asarray(w) / w_eps)
        return s[..., :, None] * np.eye(4)


class BodyDynamics:
    """The equations of motion in the body frame, ``u = R(phi)^T v`` (docs/design.md §2.2).

    With ``g = (1/r) F0^T net_torque`` (generalized force, body frame), ``k = 4 Jw / r^2``::

        (m + k) udot_x = g_x + m_c vphi u_y
        (m + k) udot_y = g_y - m_c vphi u_x
        (Jz + k a^2) vphidot = g_phi

    where ``m_c = m`` for Newton-Euler (the world-frame gyroscopic coefficient
    ``c = k / (m + k)``) and ``m_c = 0`` for the paper's eq. (10) (``c = 1``). Vectorized:
    ``u`` is (3, N) and the parameters broadcast over N.
    """

    def __init__(self, r: float, a: float) -> None:
        self.r, self.a = r, a
        self.f0_r = wheel_matrix(0.0, a) / r        # w = F0 u / r
        self.f0t_r = self.f0_r.T.copy()              # g = F0^T net / r

    def wheel_speeds(self, u: np.ndarray) -> np.ndarray:
        """``w = F0 u / r`` (4, N) for body velocities ``u`` (3, N)."""
        return self.f0_r @ u

    def rates(self, u: np.ndarray, tau: np.ndarray, m_c: np.ndarray, inv_mt: np.ndarray,
              inv_jt: np.ndarray, friction: Friction) -> np.ndarray:
        """``udot`` (3, ...) for body velocities ``u`` (3, ...) and torques ``tau`` (4, ...).

        m_c: the mass of the centripetal term (see the class docstring); inv_mt:
        ``1 / (m + k)``; inv_jt: ``1 / (Jz + k a^2)``.
        """
        g = self.f0t_r @ friction.net(tau, self.wheel_speeds(u))
        out = np.empty(np.shape(u))
        mu = m_c * u[2]
        out[0] = (g[0] + mu * u[1]) * inv_mt
        out[1] = (g[1] - mu * u[0]) * inv_mt
        out[2] = g[2] * inv_jt
        return out

    @staticmethod
    def inertia(p: RobotParams) -> tuple[float, float, float]:
        """``(m_c, 1 / (m + k), 1 / (Jz + k a^2))`` of the class docstring for ``p``."""
        k = 4.0 * p.Jw / p.r**2
        m_c = 0.0 if p.model_variant == 1 else p.m
        return m_c, 1.0 / (p.m + k), 1.0 / (p.Jz + k * p.a**2)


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
    """vdot of the wheel-driven world velocity (Newton-Euler, or eq. 10 for variant 1).

    The body-frame rates of :class:`BodyDynamics` turned into the world frame:
    ``vdot = R(phi) (udot + vphi [-u_y, u_x, 0])`` with ``u = R(phi)^T v``.
    """
    rot = rotation(phi)
    u = rot.T @ np.asarray(v, dtype=float)
    udot = BodyDynamics(p.r, p.a).rates(u, np.asarray(tau, dtype=float),
                                        *BodyDynamics.inertia(p), p.friction)
    return rot @ (udot + u[2] * np.array([-u[1], u[0], 0.0]))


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
