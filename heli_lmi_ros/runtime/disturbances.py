"""Disturbances of a simulated flight, all off by default: steady wind, Dryden turbulence, odometry noise and bias.

The air (:class:`Air`): the air mass moves at the steady ``wind_ned`` plus the gusts of
:class:`~heli_lmi_ros.model.turbulence.DrydenTurbulence` (MIL-F-8785C low altitude, ``turbulence_level`` or
``turbulence_w20``, at ``turbulence_altitude``).  The gust components u, v, w are along the mean wind's
horizontal direction (north when there is none), across it to the right, and down.  Hover treatment: the
convection speed of the frozen field is the mean airspeed of a vehicle holding station, the steady wind's
speed, floored at ``turbulence_min_speed`` (:mod:`heli_lmi_ros.model.turbulence`, "Hover"); it is fixed for the run
(the vehicle's own excursions about hover are not followed, which keeps the exact discretisation one matrix
exponential per run).  A plant samples the air once a step and holds it over the step.

The sensor (:class:`OdometrySensor`): each published odometry carries the state plus a bias and white
Gaussian noise per channel of :data:`ODOM_CHANNELS` (body velocities, body rates, Euler angles), one draw per
message; position and flapping are exact.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from heli_lmi_ros.model.hover import STATE_NAMES
from heli_lmi_ros.model.turbulence import W20, DrydenTurbulence, low_altitude_scales
from heli_lmi_ros.runtime.plant import Pose

#: The parameters of the disturbances (heli_lmi_ros.settings), in the order of the parameter table.
PARAMS: tuple[str, ...] = (
    "wind_ned",
    "turbulence_level",
    "turbulence_w20",
    "turbulence_altitude",
    "turbulence_min_speed",
    "turbulence_seed",
    "odom_noise_std",
    "odom_bias",
    "odom_noise_seed",
)
#: The odometry channels the sensor model perturbs, in the order of ``odom_noise_std`` and ``odom_bias``.
ODOM_CHANNELS: tuple[str, ...] = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi")
_ODOM_IDX = np.array([STATE_NAMES.index(n) for n in ODOM_CHANNELS])
_ANGLES = np.array([ODOM_CHANNELS.index(n) for n in ("phi", "theta", "psi")])


class Air:
    """Velocity of the air mass, NED, m/s: steady wind plus Dryden gusts (module docstring).

    Parameters
    ----------
    wind : array_like, shape (3,)
        Steady wind, NED, m/s (the velocity the air moves at, not where it comes from).
    turbulence : DrydenTurbulence, optional
        Gust generator (None: steady air).
    """

    def __init__(self, wind: np.ndarray, turbulence: DrydenTurbulence | None = None) -> None:
        self.wind = np.array(wind, dtype=float)
        self.turbulence = turbulence
        self.speed = float(np.linalg.norm(self.wind))  # the convection speed before the floor
        heading = math.atan2(self.wind[1], self.wind[0])  # atan2(0, 0) = 0: north without a horizontal wind
        c, s = math.cos(heading), math.sin(heading)
        # gust axes (along, across to the right, down) -> NED
        self._gust_to_ned = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def step(self, dt: float) -> np.ndarray:
        """Advance by dt (s); return the air velocity (3,), NED, m/s, to hold over the step."""
        if self.turbulence is None:
            return self.wind
        return self.wind + self._gust_to_ned @ self.turbulence.step(self.speed, dt)


def turbulence_w20(params: Mapping[str, Any]) -> float:
    """Return the wind at 20 ft (m/s) of the parameters: ``turbulence_w20`` when > 0, else the level's (0: none)."""
    if params["turbulence_w20"] > 0.0:
        return float(params["turbulence_w20"])
    return W20.get(params["turbulence_level"], 0.0)


def air_from_params(params: Mapping[str, Any]) -> Air | None:
    """Return the air of the parameters, or None when it is still (no wind, no turbulence: the plant untouched)."""
    w20 = turbulence_w20(params)
    wind = np.asarray(params["wind_ned"], dtype=float)
    if w20 == 0.0 and not np.any(wind):
        return None
    turbulence = None
    if w20 > 0.0:
        scales = low_altitude_scales(params["turbulence_altitude"], w20)
        turbulence = DrydenTurbulence(scales, params["turbulence_seed"], params["turbulence_min_speed"])
    return Air(wind, turbulence)


class OdometrySensor:
    """Bias and white noise on the odometry channels :data:`ODOM_CHANNELS` (module docstring).

    Parameters
    ----------
    std, bias : array_like, shape (1,) or (9,)
        Per channel (one value: every channel), in the channel's unit (m/s, rad/s, rad).
    seed : int
        The noise of a seed is the same on every run.
    """

    def __init__(self, std: np.ndarray, bias: np.ndarray, seed: int) -> None:
        n = len(ODOM_CHANNELS)
        self.std = np.broadcast_to(np.asarray(std, dtype=float), (n,)).copy()
        self.bias = np.broadcast_to(np.asarray(bias, dtype=float), (n,)).copy()
        self.rng = np.random.default_rng(seed)
        # the quaternion is rebuilt from the perturbed Euler angles only where they are perturbed
        self._touches_attitude = bool(np.any(self.std[_ANGLES]) or np.any(self.bias[_ANGLES]))

    def measure(self, pose: Pose) -> Pose:
        """Return the pose the odometry carries: the channels plus bias plus one noise draw each."""
        x = pose.x.copy()
        x[_ODOM_IDX] += self.bias + self.std * self.rng.standard_normal(len(ODOM_CHANNELS))
        return Pose(x, pose.position, None if self._touches_attitude else pose.attitude)


def sensor_from_params(params: Mapping[str, Any]) -> OdometrySensor | None:
    """Return the odometry sensor of the parameters, or None when it is exact (no noise, no bias)."""
    std, bias = params["odom_noise_std"], params["odom_bias"]
    if not (np.any(std) or np.any(bias)):
        return None
    return OdometrySensor(np.asarray(std), np.asarray(bias), params["odom_noise_seed"])
