"""Disturbance observers: estimate the body-frame disturbance ``f`` of eq. (23-24).

* :class:`SlidingModeObserver` - the paper's SMO (eq. 27-31), sub-stepped;
* :class:`ExtendedStateObserver` - linear ESO (the paper's ref. 28);
* :class:`EKFObserver` - filterpy EKF with ``f`` as an augmented random walk.

All follow :class:`DisturbanceObserver` (``reset(pose)``, ``update(pose, wheel_speed, dt)``,
``estimate``); :func:`make_observer` builds one from a kind name and :class:`ObserverSettings`.
"""

from __future__ import annotations

from plant_fmu.reference import RobotParams

from .base import DisturbanceObserver, ObserverDiverged, ObserverSettings, wrap_angle
from .ekf import EKFObserver, encoder_pose_noise, pose_residual
from .eso import ExtendedStateObserver
from .smo import SlidingModeObserver

__all__ = [
    "OBSERVER_KINDS",
    "DisturbanceObserver",
    "EKFObserver",
    "ExtendedStateObserver",
    "ObserverDiverged",
    "ObserverSettings",
    "SlidingModeObserver",
    "encoder_pose_noise",
    "make_observer",
    "pose_residual",
    "wrap_angle",
]

#: The kinds :func:`make_observer` knows ("none": no observer).
OBSERVER_KINDS = ("none", "smo", "eso", "ekf")


def make_observer(kind: str, params: RobotParams,
                  settings: ObserverSettings | None = None) -> DisturbanceObserver | None:
    """The observer for ``kind`` in :data:`OBSERVER_KINDS` (``None`` for "none").

    ``settings`` defaults to :class:`ObserverSettings` (the paper's SMO gains).
    """
    s = ObserverSettings() if settings is None else settings
    key = str(kind).strip().lower()
    if key == "none":
        return None
    if key == "smo":
        return SlidingModeObserver(params, s.smo_k1, s.smo_k2, s.smo_k3, substeps=s.substeps)
    if key == "eso":
        return ExtendedStateObserver(params, s.eso_bandwidth, substeps=s.substeps)
    if key == "ekf":
        return EKFObserver(params, q_f=s.ekf_q_f, pose_std=s.ekf_pose_std, q_pose=s.ekf_q_pose)
    raise ValueError(f"unknown observer kind {kind!r}; expected one of "
                     f"{', '.join(OBSERVER_KINDS)}")
