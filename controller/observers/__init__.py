"""Disturbance observers: estimate the body-frame disturbance ``f`` of eq. (23-24).

* :class:`SlidingModeObserver` - the paper's SMO (eq. 27-31), sub-stepped;
* :class:`ExtendedStateObserver` - linear ESO (the paper's ref. 28);
* :class:`EKFObserver` - filterpy EKF with ``f`` as an augmented random walk.

All follow :class:`DisturbanceObserver` (``reset(pose)``, ``update(pose, wheel_speed, dt)``,
``estimate``) and build themselves from their ``Settings`` (``from_settings``).

Adding an observer: a module with a :class:`DisturbanceObserver` subclass (``name``,
``Settings``, ``_reset``, ``_update``), one line in :data:`OBSERVERS`, and its tests. The
scenario's ``[observer.NAME]`` section, the controller names ``NAME-TRIGGER`` and the
command line's lists follow from the registry.
"""

from __future__ import annotations

from collections.abc import Sequence

from controller.settings import registry_section
from plant_fmu.reference import RobotParams

from .base import DisturbanceObserver, ObserverDiverged, wrap_angle
from .ekf import EKFObserver, encoder_pose_noise, pose_residual
from .eso import ExtendedStateObserver
from .smo import SlidingModeObserver

__all__ = [
    "OBSERVERS",
    "DisturbanceObserver",
    "EKFObserver",
    "ExtendedStateObserver",
    "ObserverDiverged",
    "ObserverSettings",
    "SlidingModeObserver",
    "build_observer",
    "encoder_pose_noise",
    "pose_residual",
    "wrap_angle",
]

OBSERVERS: dict[str, type[DisturbanceObserver]] = {
    cls.name: cls for cls in (SlidingModeObserver, ExtendedStateObserver, EKFObserver)
}
"""The observers by name (the first part of a controller name, e.g. ``smo-hetmpc``)."""

ObserverSettings = registry_section("ObserverSettings", OBSERVERS, module=__name__)
"""The ``[observer]`` section: one ``[observer.NAME]`` table per observer with settings."""


def build_observer(name: str, params: RobotParams, section: ObserverSettings,
                   pose_noise: Sequence[float]) -> DisturbanceObserver:
    """The observer called ``name`` from the ``[observer]`` section.

    Parameters
    ----------
    name : str
        A key of :data:`OBSERVERS` (``smo``, ``eso``, ``ekf``).
    params : RobotParams
        The controller's model of the robot (its geometry enters eq. 26).
    section : ObserverSettings
        The scenario's ``[observer]`` section.
    pose_noise : sequence of float
        The pose noise std the scenario declares ``[m, m, rad]`` (the EKF's ``R``).

    Returns
    -------
    DisturbanceObserver
    """
    cls = OBSERVERS[name]
    return cls.from_settings(params, getattr(section, name, cls.Settings()), pose_noise)
