"""What the controller applies once the stored MPC sequence is used up (docs/design.md §4.6).

After a solve at ``t_k`` the controller plays the ``Np`` inputs ``u*(t_k + j | t_k)``. With
``trigger.max_interval > Np`` and no event, the interval goes on past the horizon, and a
continuation law decides the inputs of steps ``j = Np .. max_interval - 1``:

* ``hold``: keep the last input;
* ``terminal-lqr``: the discrete LQR law of the solve's own model (eq. 15) and weights,
  carried to the current heading. The model is isotropic in the plane (every block of
  ``G`` commutes with a rotation of x, y and of vx, vy; ``H`` and ``d`` turn with the
  heading), so at heading ``phi = phi_k + delta`` it is ``(G, T H, T d)`` with
  ``T = blockdiag(R(delta), R(delta))`` and its LQR gain is ``K T^T``:

      u_j = u_r,j - K T^T (x_j - r_j),      K = dlqr(G, H, diag(Q), diag(R)),
      u_r,j = H_v^+ R(delta)^T (r_v,j+1 - G_vv r_v,j)   (keeps the reference velocity),

  with ``r`` the reference the QP tracks (velocity shifted by ``R(phi) f_hat``), ``H_v``,
  ``G_vv`` the velocity rows of ``H`` and ``G`` (the velocity does not depend on the pose),
  and ``u`` saturated by the QP's bounds ``|u| <= u_max``, ``|u - u_prev| <= du_max``.
  ``R`` weights ``u`` here (the QP weights ``Delta u`` with it).

Each law also predicts the states of the continued interval on that model (from the QP's
predicted ``x(t_k + Np)``, nominal, no noise), which the prediction-error trigger (ETMPC)
compares the measured state with.

Adding a law: a :class:`Continuation` subclass with ``name`` and ``law``, and a line in
:data:`CONTINUATIONS`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from plant_fmu.reference import rotation

if TYPE_CHECKING:
    from controller.mpc import MPC, MPCSolution

__all__ = ["CONTINUATIONS", "Continuation", "Hold", "TerminalLQR"]


class Continuation(ABC):
    """A law for the steps after the stored sequence, until an event or ``max_interval``.

    Parameters
    ----------
    mpc : MPC
        The controller's MPC: its weights, bounds and step.
    """

    name: ClassVar[str] = "abstract"

    def __init__(self, mpc: MPC) -> None:
        self.mpc = mpc
        self._ref: np.ndarray | None = None
        self._solution: MPCSolution | None = None
        self._states: np.ndarray | None = None
        self._started = False

    def begin(self, solution: MPCSolution, reference: np.ndarray | None) -> None:
        """Start an interval after a successful solve.

        Nothing is computed here: the law's setup (:meth:`_start`) and its predicted states
        wait until a step past the horizon needs them, because most intervals end within it
        (ETMPC's nearly every one).

        Parameters
        ----------
        solution : MPCSolution
            The solve at ``t_k`` (its sequence, predictions and model ``G, H, d``).
        reference : numpy.ndarray or None
            (M, 6) reference states ``r(t_k + j)``, j = 1..M, M >= Np (M = ``max_interval``);
            None when no interval runs past the horizon.
        """
        assert solution.u is not None and solution.x_pred is not None and solution.d is not None
        self._solution = solution
        self._ref = None if reference is None else np.asarray(reference, dtype=float)
        self._states = None
        self._started = False

    def predicted(self, j: int) -> np.ndarray | None:
        """The predicted state ``x(t_k + j)`` (6,): the QP's for j <= Np, then the law's on
        the solve's model (from the QP's ``x(t_k + Np)``, nominal, no noise) up to j = M
        (computed at the first such j of the interval); None past M."""
        assert self._solution is not None and self._solution.x_pred is not None
        if j < len(self._solution.x_pred):
            return self._solution.x_pred[j]
        if self._ref is None or j > len(self._ref):
            return None
        if self._states is None:
            self._states = self._predict()
        return self._states[j]

    def _predict(self) -> np.ndarray:
        """(M + 1, 6) predicted states of the whole interval (:meth:`predicted`)."""
        solution, reference = self._solution, self._ref
        assert solution is not None and solution.u is not None and reference is not None
        states = [*solution.x_pred]
        u_prev = solution.u[-1]
        for j in range(len(solution.u), len(reference)):
            u = self.input(j, states[j], u_prev)
            T = self.turn(states[j][2])
            states.append(solution.G @ states[j] + T @ (solution.H @ u + solution.d))
            u_prev = u
        return np.array(states)

    def turn(self, phi: float) -> np.ndarray:
        """``T = blockdiag(R(delta), R(delta))`` (6x6), ``delta = phi - phi_k``."""
        assert self._solution is not None and self._solution.x_pred is not None
        r = rotation(phi - self._solution.x_pred[0, 2])
        out = np.zeros((6, 6))
        out[0:3, 0:3] = out[3:6, 3:6] = r
        return out

    def tracked(self, j: int, phi: float, rows: int = 1) -> np.ndarray:
        """The reference the QP would track at ``t_k + j ..`` (``rows`` rows, 1 <= j <= M, the
        last row repeated past M) at heading ``phi``: its velocity shifted by ``R(phi) f_hat``
        (:meth:`controller.mpc.MPC.tracked_reference` with the solve's ``d`` turned to
        ``phi``). One row: shape (6,); more: (rows, 6)."""
        out = self._tracked(j, rows, self.turn(phi))
        return out[0] if rows == 1 else out

    def _tracked(self, j: int, rows: int, turn: np.ndarray) -> np.ndarray:
        """:meth:`tracked`'s (rows, 6) with the heading's ``turn`` already computed."""
        assert self._ref is not None and self._solution is not None
        last = len(self._ref) - 1
        picked = self._ref[[min(j - 1 + i, last) for i in range(rows)]]
        return self.mpc.tracked_reference(picked, turn @ self._solution.d)

    def input(self, j: int, x: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """The input at step ``t_k + j`` (j >= Np) for the measured state ``x``, saturated.

        Parameters
        ----------
        j : int
            Steps since the solve; ``Np <= j < M``.
        x : numpy.ndarray
            (6,) measured state.
        u_prev : numpy.ndarray
            (4,) the input of the step before.

        Returns
        -------
        numpy.ndarray
            (4,) ``u`` within ``|u| <= u_max`` and ``|u - u_prev| <= du_max``.
        """
        self._ready()
        du, u_max = self.mpc.settings.du_max, self.mpc.u_max
        # np.clip's numbers, without its per-call wrapper (called per step)
        u = np.minimum(np.maximum(self.law(j, x, u_prev), u_prev - du), u_prev + du)
        return np.minimum(np.maximum(u, -u_max), u_max)

    def _ready(self) -> None:
        """Run :meth:`_start` once per interval, before the law's first use."""
        if not self._started:
            assert self._solution is not None
            self._start(self._solution)
            self._started = True

    def _start(self, solution: MPCSolution) -> None:  # noqa: B027 - optional hook
        """Precompute what the law needs from the solve (hook; runs at the interval's first
        step past the horizon, or at the first use of the law's attributes)."""

    @abstractmethod
    def law(self, j: int, x: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """The unsaturated input at ``t_k + j``."""


class Hold(Continuation):
    """Keep the last input (the stored sequence's last entry, then whatever was applied)."""

    name = "hold"

    def law(self, j: int, x: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        return u_prev


class TerminalLQR(Continuation):
    """The discrete LQR law of the solve's model and the MPC's weights (module docstring)."""

    name = "terminal-lqr"

    def _start(self, solution: MPCSolution) -> None:
        import control  # python-control, only where the law is used

        s = self.mpc.settings
        G, H = solution.G, solution.H
        self._K, _, _ = control.dlqr(G, H, np.diag(s.Q), np.diag(s.R))
        self._hv_pinv = np.linalg.pinv(H[3:6])
        self._gvv = G[3:6, 3:6]

    @property
    def K(self) -> np.ndarray:
        """(4, 6) gain of the interval's solve, the DARE solution of
        ``(G, H, diag(Q), diag(R))``."""
        self._ready()
        return self._K

    def feedforward(self, j: int, phi: float) -> np.ndarray:
        """``u_r,j`` (4,): the input that takes the reference velocity from j to j + 1."""
        return self._law(j, phi)[0]

    def _law(self, j: int, phi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(u_r,j, r_j, T)`` at heading ``phi``."""
        self._ready()
        turn = self.turn(phi)
        r_now, r_next = self._tracked(j, 2, turn)
        u_r = self._hv_pinv @ (turn[3:6, 3:6].T @ (r_next[3:6] - self._gvv @ r_now[3:6]))
        return u_r, r_now, turn

    def law(self, j: int, x: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        u_r, r_now, turn = self._law(j, float(x[2]))
        return u_r - self._K @ (turn.T @ (x - r_now))


CONTINUATIONS: dict[str, type[Continuation]] = {cls.name: cls for cls in (Hold, TerminalLQR)}
"""The continuation laws by name (``trigger.continuation``)."""
