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

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Literal

import numpy as np
from scipy.integrate import solve_ivp

N_STATES = 10

Bound = Literal["positive", "nonnegative", "finite", "choice", "tolerance"]

#: Values a "tolerance" parameter may take besides 0 (``model.c``'s REL_TOL_MIN, REL_TOL_MAX).
TOLERANCE_RANGE = (1e-13, 1e-2)


@dataclass(frozen=True)
class Parameter:
    """One FMU parameter: the facts its users share.

    ``model.c``, ``modelDescription.xml``, the scenario's ``[plant]`` section and the
    identification report all take these facts from here.

    Attributes
    ----------
    name : str
        FMU variable name.
    unit : str
        FMI unit string.
    default : float
        Start value.
    description : str
        The FMU's description text.
    bound : {"positive", "nonnegative", "finite", "choice", "tolerance"}
        What values are valid: "positive" > 0, "nonnegative" >= 0, "finite", "choice": one
        of ``choices``, "tolerance": 0 or within :data:`TOLERANCE_RANGE`.
    identified : bool
        Whether identification fits it.
    choices : tuple of int
        The allowed values when ``bound`` is "choice" (empty otherwise).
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
    Parameter("fs", "N.m", 0.0, "Stribeck friction: static torque above the Coulomb torque at "
              "rest, each wheel (0: no Stribeck effect)", "nonnegative", True),
    Parameter("w_s", "rad/s", 0.5, "Stribeck wheel speed: the static excess decays as "
              "exp(-(w/w_s)^2)", "positive"),
    Parameter("r", "m", 0.05, "wheel radius", "positive"),
    Parameter("L", "m", 0.35, "longitudinal distance from the centre to the wheel axles "
              "(eq. 11)", "positive"),
    Parameter("l", "m", 0.25, "lateral distance from the centre to the wheels (eq. 11)",
              "positive"),
    Parameter("w_eps", "rad/s", 0.01, "wheel speed scale of the smooth sign tanh(w/w_eps) in "
              "the Coulomb friction", "positive"),
    Parameter("h_max", "s", 0.01, "upper bound on the integration step inside doStep",
              "positive"),
    Parameter("rel_tol", "1", 1e-11, "relative tolerance of the step-size control inside doStep "
              "(0: fixed-step RK4 with sub-steps of h_max)", "tolerance"),
    Parameter("x0", "m", 0.0, "initial x position"),
    Parameter("y0", "m", 0.0, "initial y position"),
    Parameter("phi0", "rad", 0.0, "initial heading"),
    Parameter("vx0", "m/s", 0.0, "initial wheel-driven world velocity along x"),
    Parameter("vy0", "m/s", 0.0, "initial wheel-driven world velocity along y"),
    Parameter("vphi0", "rad/s", 0.0, "initial yaw rate"),
    Parameter("model_variant", "", 0, "0: Newton-Euler dynamics (docs/design.md §2); "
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

    Attributes
    ----------
    m : float
        Total mass [kg].
    Jz : float
        Yaw inertia [kg m^2].
    Jw : float
        Wheel inertia incl. reflected motor inertia [kg m^2].
    D_theta : float
        Viscous wheel friction [N m s/rad].
    fc : tuple of 4 float
        Coulomb friction torque per wheel [N m].
    fs : float
        Stribeck excess torque at rest, each wheel [N m] (0: none).
    w_s : float
        Stribeck speed [rad/s].
    r : float
        Wheel radius [m].
    L, l : float
        Half wheel base and half track [m].
    w_eps : float
        Speed scale of the smooth sign [rad/s].
    model_variant : int
        0 Newton-Euler, 1 eq. (10).
    """

    m: float = _default("m")
    Jz: float = _default("Jz")
    Jw: float = _default("Jw")
    D_theta: float = _default("D_theta")
    fc: tuple[float, float, float, float] = tuple(_default(f"fc{i}") for i in range(1, 5))
    fs: float = _default("fs")
    w_s: float = _default("w_s")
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
        return Friction.from_values(self.values(), self.w_eps, self.w_s)

    def values(self) -> dict[str, float]:
        """The physical parameters by FMU variable name (``fc`` as ``fc1..fc4``).

        Returns
        -------
        dict of str to float
            Every field under its FMU name, ``fc`` split into ``fc1..fc4`` and
            ``model_variant`` as an int.
        """
        out: dict[str, float] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "fc":
                out.update({f"fc{i + 1}": float(c) for i, c in enumerate(value)})
            else:
                out[f.name] = value
        return out

    def with_values(self, values: dict[str, float]) -> RobotParams:
        """A copy with the FMU-named ``values`` replaced.

        Parameters
        ----------
        values : dict of str to float
            New values by FMU variable name (``fc1..fc4`` for ``fc``); names that are not
            physical parameters here (``h_max``, start states, ...) are ignored.

        Returns
        -------
        RobotParams
            The copy; parameters absent from ``values`` keep their value.
        """
        fc = tuple(float(values.get(f"fc{i + 1}", self.fc[i])) for i in range(4))
        names = {f.name for f in fields(self)} - {"fc", "model_variant"}
        kwargs = {k: float(values[k]) for k in names if k in values}
        if "model_variant" in values:
            kwargs["model_variant"] = int(values["model_variant"])
        return replace(self, fc=fc, **kwargs)

    @classmethod
    def from_fmu_names(cls, values: dict[str, float]) -> RobotParams:
        """Build from FMU variable names (defaults for the missing ones).

        Parameters
        ----------
        values : dict of str to float
            Values by FMU variable name, as for :meth:`with_values`.

        Returns
        -------
        RobotParams
            The defaults with ``values`` applied.
        """
        return cls().with_values(values)


@dataclass(frozen=True)
class Friction:
    """Wheel friction ``D_theta w + (fc + fs exp(-(w / w_s)^2)) tanh(w / w_eps)`` per wheel.

    Viscous plus Coulomb friction (eq. 5-8) with a smooth sign, and a Stribeck term: at rest
    the friction torque is ``fc + fs``, falling to ``fc`` over wheel speeds of a few ``w_s``
    (docs/design.md §2.3; ``fs = 0`` is the model of the paper). The law of ``model.c``:
    change both together. The parameters may be arrays that broadcast against ``w``
    (identification simulates batches of parameter sets). The viscous part is linear in
    ``w`` and carried by the controller's prediction model; the rest (:meth:`feedforward`)
    is what the controller compensates, ``tau = u + feedforward(w)`` (eq. 12).

    Attributes
    ----------
    D_theta : float or ndarray
        Viscous coefficient [N m s/rad]; an array of shape (N,) for a batch.
    fc : ndarray, shape (4,) or (4, N)
        Coulomb torques [N m].
    fs : float or ndarray
        Stribeck excess torque at rest, each wheel [N m]; shape (N,) for a batch.
    w_eps : float
        Speed scale of the smooth sign [rad/s].
    w_s : float or ndarray
        Stribeck speed [rad/s]; shape (N,) for a batch.
    """

    D_theta: float | np.ndarray
    fc: np.ndarray
    fs: float | np.ndarray
    w_eps: float
    w_s: float | np.ndarray

    #: parameters of :meth:`feedforward`, in the order of :meth:`feedforward_regressors`.
    FEEDFORWARD_PARAMETERS = ("fc1", "fc2", "fc3", "fc4", "fs")

    @classmethod
    def from_values(cls, values: Mapping[str, float | np.ndarray], w_eps: float,
                    w_s: float) -> Friction:
        """The law from parameters by FMU name (``D_theta``, ``fc1..fc4``, ``fs``).

        Parameters
        ----------
        values : mapping of str to float or ndarray
            ``D_theta``, ``fc1..fc4`` and ``fs`` (other keys are ignored); each a number or
            an array over a batch, ``fc`` then stacked to (4, N).
        w_eps : float
            Speed scale of the smooth sign [rad/s].
        w_s : float or ndarray
            Stribeck speed [rad/s], a number or an array over the batch.

        Returns
        -------
        Friction
        """
        fc = np.array([values[f"fc{i}"] for i in range(1, 5)], dtype=float)
        return cls(values["D_theta"], fc, values["fs"], w_eps, w_s)

    @functools.cached_property
    def _stribeck(self) -> bool:
        """Whether any ``fs`` is nonzero (asked per controller step: computed once)."""
        return bool(np.any(self.fs))

    def feedforward(self, w: np.ndarray) -> np.ndarray:
        """The nonlinear torque ``(fc_i + fs exp(-(w_i/w_s)^2)) tanh(w_i / w_eps)`` [N m].

        Parameters
        ----------
        w : ndarray, shape (4,) or (4, N)
            Wheel speeds [rad/s], broadcasting against ``fc``.

        Returns
        -------
        ndarray
            Torque per wheel [N m], the broadcast shape of ``fc`` and ``w``.
        """
        w = np.asarray(w)
        smooth_sign = np.tanh(w / self.w_eps)
        if not self._stribeck:
            return self.fc * smooth_sign    # no Stribeck term (the default): no exp
        return (self.fc + self.fs * np.exp(-(w / self.w_s) ** 2)) * smooth_sign

    def net(self, tau: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Wheel torque left after friction, ``tau - D_theta w - feedforward(w)``.

        Parameters
        ----------
        tau : ndarray, shape (4,) or (4, N)
            Wheel torques [N m].
        w : ndarray, shape (4,) or (4, N)
            Wheel speeds [rad/s].

        Returns
        -------
        ndarray
            Net torque per wheel [N m].
        """
        return tau - self.D_theta * w - self.feedforward(w)

    def slope_bound(self) -> float:
        """Largest ``d torque / d w`` (at ``w = 0``): the stiffness of the friction.

        Returns
        -------
        float
            ``max(D_theta) + (max(fc) + max(fs)) / w_eps`` [N m s/rad] (the maxima over
            wheels and batch).
        """
        return float(np.max(self.D_theta) + (np.max(self.fc) + np.max(self.fs)) / self.w_eps)

    @staticmethod
    def feedforward_regressors(w: np.ndarray, w_eps: float, w_s: float) -> np.ndarray:
        """``d feedforward_i / d p_j`` for ``p`` in :attr:`FEEDFORWARD_PARAMETERS`.

        The torque is linear in these parameters, so the regression of identification uses
        them as columns.

        Parameters
        ----------
        w : ndarray, shape (..., 4)
            Wheel speeds [rad/s].
        w_eps : float
            Speed scale of the smooth sign [rad/s].
        w_s : float
            Stribeck speed [rad/s].

        Returns
        -------
        ndarray, shape (..., 4, 5)
            Wheel i, parameter j < 4: ``tanh(w_i / w_eps)`` where ``i == j``, zero
            elsewhere; parameter 4 (``fs``): ``exp(-(w_i / w_s)^2) tanh(w_i / w_eps)``.
        """
        basis = Friction.feedforward_basis(w, w_eps, w_s)
        return np.concatenate([basis[..., :1] * np.eye(4), basis[..., 1:]], axis=-1)

    @staticmethod
    def feedforward_basis(w: np.ndarray, w_eps: float, w_s: float) -> np.ndarray:
        """The two functions of one wheel's speed that :meth:`feedforward_regressors` holds.

        Parameters
        ----------
        w : ndarray, shape (..., 4)
            Wheel speeds [rad/s].
        w_eps : float
            Speed scale of the smooth sign [rad/s].
        w_s : float
            Stribeck speed [rad/s].

        Returns
        -------
        ndarray, shape (..., 4, 2)
            Per wheel ``tanh(w_i / w_eps)`` (the ``fc_i`` column) and
            ``exp(-(w_i / w_s)^2) tanh(w_i / w_eps)`` (the ``fs`` column).
        """
        w = np.asarray(w)
        s = np.tanh(w / w_eps)
        return np.stack([s, np.exp(-(w / w_s) ** 2) * s], axis=-1)


class BodyDynamics:
    """The equations of motion in the body frame, ``u = R(phi)^T v`` (docs/design.md §2.2).

    With ``g = (1/r) F0^T net_torque`` (generalized force, body frame), ``k = 4 Jw / r^2``::

        (m + k) udot_x = g_x + m_c vphi u_y
        (m + k) udot_y = g_y - m_c vphi u_x
        (Jz + k a^2) vphidot = g_phi

    where ``m_c = m`` for Newton-Euler (the world-frame gyroscopic coefficient
    ``c = k / (m + k)``) and ``m_c = 0`` for the paper's eq. (10) (``c = 1``). Vectorized:
    ``u`` is (3, N) and the parameters broadcast over N.

    Parameters
    ----------
    r : float
        Wheel radius [m].
    a : float
        Lever arm ``a = L + l`` of eq. (2) [m].

    Attributes
    ----------
    r, a : float
        The parameters above.
    f0_r : ndarray, shape (4, 3)
        ``F0 / r``: ``w = F0 u / r``.
    f0t_r : ndarray, shape (3, 4)
        ``F0^T / r``: ``g = F0^T net / r``.
    """

    def __init__(self, r: float, a: float) -> None:
        self.r, self.a = r, a
        self.f0_r = wheel_matrix(0.0, a) / r        # w = F0 u / r
        self.f0t_r = self.f0_r.T.copy()              # g = F0^T net / r

    def wheel_speeds(self, u: np.ndarray) -> np.ndarray:
        """``w = F0 u / r`` (4, N) for body velocities ``u`` (3, N).

        Parameters
        ----------
        u : ndarray, shape (3, N) or (3,)
            Body-frame velocities ``[u_x, u_y, vphi]`` [m/s, m/s, rad/s].

        Returns
        -------
        ndarray, shape (4, N) or (4,)
            Wheel speeds [rad/s].
        """
        return self.f0_r @ u

    def rates(self, u: np.ndarray, tau: np.ndarray, m_c: np.ndarray, inv_mt: np.ndarray,
              inv_jt: np.ndarray, friction: Friction) -> np.ndarray:
        """``udot`` (3, ...) for body velocities ``u`` (3, ...) and torques ``tau`` (4, ...).

        Parameters
        ----------
        u : ndarray, shape (3, ...)
            Body-frame velocities ``[u_x, u_y, vphi]`` [m/s, m/s, rad/s].
        tau : ndarray, shape (4, ...)
            Wheel torques [N m].
        m_c : float or ndarray
            The mass of the centripetal term (see the class docstring) [kg].
        inv_mt : float or ndarray
            ``1 / (m + k)`` [1/kg].
        inv_jt : float or ndarray
            ``1 / (Jz + k a^2)`` [1/(kg m^2)].
        friction : Friction
            The wheel friction law.

        Returns
        -------
        ndarray, shape (3, ...)
            ``udot`` [m/s^2, m/s^2, rad/s^2].
        """
        g = self.f0t_r @ friction.net(tau, self.wheel_speeds(u))
        out = np.empty(np.shape(u))
        mu = m_c * u[2]
        out[0] = (g[0] + mu * u[1]) * inv_mt
        out[1] = (g[1] - mu * u[0]) * inv_mt
        out[2] = g[2] * inv_jt
        return out

    def inertia(self, m, Jz, Jw, paper_model: bool = False) -> tuple:  # noqa: N803
        """``(m_c, 1 / (m + k), 1 / (Jz + k a^2))`` of the class docstring.

        Parameters
        ----------
        m, Jz, Jw : float or ndarray
            Mass [kg], yaw and wheel inertia [kg m^2]; arrays for a batch.
        paper_model : bool
            The paper's eq. (10) (``m_c = 0``) instead of Newton-Euler.

        Returns
        -------
        tuple
            ``m_c`` [kg], ``1 / (m + k)`` [1/kg] and ``1 / (Jz + k a^2)`` [1/(kg m^2)], the
            arguments ``m_c, inv_mt, inv_jt`` of :meth:`rates`. The denominators are floored
            (1e-12 kg, 1e-15 kg m^2), so a fit that tries a zero inertia stays finite.
        """
        k = 4.0 * Jw / self.r**2
        m_c = 0.0 * m if paper_model else m
        return (m_c, 1.0 / np.maximum(m + k, 1e-12),
                1.0 / np.maximum(Jz + k * self.a**2, 1e-15))


def rotation(phi: float) -> np.ndarray:
    """R(phi) of eq. (3): body frame to world frame, 3x3.

    Parameters
    ----------
    phi : float
        Heading [rad].

    Returns
    -------
    ndarray, shape (3, 3)
        The rotation about z by ``phi`` (the yaw row and column are the identity's).
    """
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wheel_matrix(phi: float, a: float) -> np.ndarray:
    """F(phi) of eq. (11), 4x3: ``w = F(phi) v / r`` for the world velocity v.

    Equal to ``F0 R(phi)^T`` with ``F0 = [[1,-1,-a],[1,1,a],[1,1,-a],[1,-1,a]]``.

    Parameters
    ----------
    phi : float
        Heading [rad] (0 gives ``F0``).
    a : float
        Lever arm ``a = L + l`` [m].

    Returns
    -------
    ndarray, shape (4, 3)
        ``F(phi)``.
    """
    c, s = np.cos(phi), np.sin(phi)
    return np.array([
        [c + s, s - c, -a],
        [c - s, c + s, a],
        [c - s, c + s, -a],
        [c + s, s - c, a],
    ])


def body_jacobian(r: float, a: float) -> np.ndarray:
    """J_r of eq. (2), 3x4: body velocity from wheel speeds.

    Parameters
    ----------
    r : float
        Wheel radius [m].
    a : float
        Lever arm ``a = L + l`` [m].

    Returns
    -------
    ndarray, shape (3, 4)
        ``J_r``, with ``u = J_r w`` (the pseudo-inverse of ``F0 / r``).
    """
    return (r / 4.0) * np.array([
        [1.0, 1.0, 1.0, 1.0],
        [-1.0, 1.0, 1.0, -1.0],
        [-1.0 / a, 1.0 / a, -1.0 / a, 1.0 / a],
    ])


def mass_matrix(p: RobotParams) -> np.ndarray:
    """Mq = diag(m, m, Jz) + (Jw/r^2) F^T F (constant, docs/design.md §2).

    Parameters
    ----------
    p : RobotParams
        The robot.

    Returns
    -------
    ndarray, shape (3, 3)
        ``diag(m + k, m + k, Jz + k a^2)`` with ``k = 4 Jw / r^2`` [kg, kg, kg m^2].
    """
    k = 4.0 * p.Jw / p.r**2
    return np.diag([p.m + k, p.m + k, p.Jz + k * p.a**2])


def gyro_coefficient(p: RobotParams) -> float:
    """Coefficient c of ``-c vphi [vy, -vx, 0]`` in vdot.

    Newton-Euler: ``(4Jw/r^2) / (m + 4Jw/r^2)``; the paper's eq. (10): 1.

    Parameters
    ----------
    p : RobotParams
        The robot (``model_variant`` selects the case).

    Returns
    -------
    float
        ``c`` (dimensionless).
    """
    if p.model_variant == 1:
        return 1.0
    k = 4.0 * p.Jw / p.r**2
    return k / (p.m + k)


def velocity_derivative(phi: float, v: np.ndarray, tau: np.ndarray, p: RobotParams) -> np.ndarray:
    """vdot of the wheel-driven world velocity (Newton-Euler, or eq. 10 for variant 1).

    The body-frame rates of :class:`BodyDynamics` turned into the world frame:
    ``vdot = R(phi) (udot + vphi [-u_y, u_x, 0])`` with ``u = R(phi)^T v``.

    Parameters
    ----------
    phi : float
        Heading [rad].
    v : ndarray, shape (3,)
        Wheel-driven world velocity ``[vx, vy, vphi]`` [m/s, m/s, rad/s].
    tau : ndarray, shape (4,)
        Wheel torques [N m].
    p : RobotParams
        The robot.

    Returns
    -------
    ndarray, shape (3,)
        ``vdot`` [m/s^2, m/s^2, rad/s^2].
    """
    rot = rotation(phi)
    u = rot.T @ np.asarray(v, dtype=float)
    dynamics = BodyDynamics(p.r, p.a)
    udot = dynamics.rates(u, np.asarray(tau, dtype=float),
                          *dynamics.inertia(p.m, p.Jz, p.Jw, p.model_variant == 1), p.friction)
    return rot @ (udot + u[2] * np.array([-u[1], u[0], 0.0]))


def state_derivative(
    state: np.ndarray, tau: np.ndarray, f_body: np.ndarray, p: RobotParams
) -> np.ndarray:
    """Time derivative of the 10-element plant state for torques ``tau`` and disturbance f.

    Parameters
    ----------
    state : ndarray, shape (10,)
        ``[x, y, phi, vx, vy, vphi, theta1..theta4]`` (module docstring).
    tau : ndarray, shape (4,)
        Wheel torques [N m].
    f_body : ndarray, shape (3,)
        Body-frame velocity disturbance ``[fx, fy, fw]`` (eq. 23-24) [m/s, m/s, rad/s].
    p : RobotParams
        The robot.

    Returns
    -------
    ndarray, shape (10,)
        ``[v + R(phi) f, vdot, w]`` with the wheel speeds ``w = F(phi) v / r``.
    """
    phi = state[2]
    v = state[3:6]
    out = np.empty(N_STATES)
    out[0:3] = v + rotation(phi) @ np.asarray(f_body)
    out[3:6] = velocity_derivative(phi, v, tau, p)
    out[6:10] = wheel_matrix(phi, p.a) @ v / p.r
    return out


def kinetic_energy(state: np.ndarray, p: RobotParams) -> float:
    """Kinetic energy of body and wheels, ``0.5 v^T Mq v`` (eq. 4 with eq. 11).

    Parameters
    ----------
    state : ndarray, shape (10,)
        Plant state; only the velocity ``v = state[3:6]`` is used.
    p : RobotParams
        The robot.

    Returns
    -------
    float
        Kinetic energy [J].
    """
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

    The integrator (DOP853) restarts at every interval so the input steps are resolved.

    Parameters
    ----------
    p : RobotParams
        The robot.
    times : ndarray, shape (N+1,)
        Sample instants [s].
    tau : ndarray, shape (N, 4)
        Torques [N m] held on ``[times[k], times[k+1])``.
    f_body : ndarray, shape (N, 3)
        Body-frame disturbances ``[fx, fy, fw]`` held on ``[times[k], times[k+1])``.
    state0 : ndarray, shape (10,)
        State at ``times[0]``.
    rtol, atol : float
        Relative and absolute tolerances of ``scipy.integrate.solve_ivp``.

    Returns
    -------
    ndarray, shape (N+1, 10)
        The states at ``times``.

    Raises
    ------
    RuntimeError
        If the integration of an interval fails.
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


def sinusoidal_inputs(n: int, step: float, seed: int = 0) -> np.ndarray:
    """A test excitation of the plant: ``n`` samples of its 7 inputs (INPUTS order).

    Sinusoidal torques within 2 N m that reverse the wheels now and then, and small
    sinusoidal disturbances, with phases drawn from ``seed`` (the FMU's accuracy tests and
    benchmark drive it with these).

    Parameters
    ----------
    n : int
        Samples.
    step : float
        Time between samples [s].
    seed : int
        Seed of the phases.

    Returns
    -------
    ndarray, shape (n, 7)
        ``tau1..tau4`` [N m], ``fx fy`` [m/s], ``fw`` [rad/s].
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n) * step
    ph = rng.uniform(0, 2 * np.pi, 7)
    tau = [1.4 * np.sin(0.7 * (i + 1) * t + ph[i]) + 0.5 * np.cos(2.3 * t + i) for i in range(4)]
    f = [0.05 * np.sin(0.3 * t + ph[4]), 0.04 * np.cos(0.5 * t + ph[5]),
         0.02 * np.sin(0.9 * t + ph[6])]
    return np.column_stack(tau + f)


STICKING_INPUTS = (0.05, -0.04, 0.06, 0.03, 0.0, 0.0, 0.0)
"""Torques below every wheel's Coulomb torque (fc = 0.09..0.12 N m) and no disturbance:
the wheels come to stick, in the stiff zone of the friction (docs/design.md §3.3)."""


def stick_and_go_inputs(n: int, step: float) -> np.ndarray:
    """:func:`sinusoidal_inputs` of seed 1 with :data:`STICKING_INPUTS` on samples [20, 60)
    and [100, 140): a run that creeps and moves again twice (``n`` >= 140 samples of
    ``step``; the FMU's tests and accuracy benchmark drive it with this)."""
    u = sinusoidal_inputs(n, step, 1)
    for a, b in ((20, 60), (100, 140)):
        u[a:b] = STICKING_INPUTS
    return u


def simulate_continuous(
    p: RobotParams,
    times: np.ndarray,
    torque: Callable[[float], np.ndarray],
    state0: np.ndarray,
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> np.ndarray:
    """Integrate the plant, without disturbance, under a torque that varies continuously.

    Unlike :func:`simulate` the torque is not held between the samples: a logged motor
    torque that follows a smooth command is such a signal (docs/design.md §6.1, ``foh``).
    One DOP853 run over the whole span, the states taken at ``times``.

    Parameters
    ----------
    p : RobotParams
        The robot.
    times : ndarray, shape (N,)
        Sample instants [s], increasing.
    torque : callable
        ``torque(t)`` -> ndarray, shape (4,): wheel torques [N m] at time t [s].
    state0 : ndarray, shape (10,)
        State at ``times[0]``.
    rtol, atol : float
        Relative and absolute tolerances of ``scipy.integrate.solve_ivp``.

    Returns
    -------
    ndarray, shape (N, 10)
        The states at ``times``.

    Raises
    ------
    RuntimeError
        If the integration fails.
    """
    times = np.asarray(times, dtype=float)
    no_disturbance = np.zeros(3)
    sol = solve_ivp(lambda t, s: state_derivative(s, torque(t), no_disturbance, p),
                    (times[0], times[-1]), np.asarray(state0, dtype=float), method="DOP853",
                    t_eval=times, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"reference integration failed: {sol.message}")
    return sol.y.T
