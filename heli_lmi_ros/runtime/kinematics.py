"""Cancelling the rigid body's kinematic terms in front of the linear gains (``kinematic_compensation``).

The rigid body's velocity and attitude equations hold terms that vanish at the hover trim and in its
linearisation, but not along a manoeuvre: the body axes turning under the velocity (``q u`` in ``w_dot``,
``-r u`` in ``v_dot``), gravity's share along the tilted axes beyond its first order, and the Euler heading rate
``(q sin phi + r cos phi) / cos theta`` beyond the linear model's. With the state measured (body velocities and
rates, attitude: all in the controller's state), the law cancels each remainder through what acts on that rate
directly, as dynamic inversion does:

* ``w``: the collective, ``du_col = -N_w / Z_col`` with the design model's ``Z_col = B[w, col]`` (the law's only
  model; on the consistent design it is the nonlinear model's own), and the pedal that holds that collective's
  yaw torque, ``du_ped = -B[r, col] / B[r, ped] du_col``;
* ``v``: no input acts on it alone (the lateral force comes with a rolling moment), so the gains are given the
  roll the remainder needs, ``phi_seen = phi + N_v / A[v, phi]``, as
  :class:`heli_lmi_ros.runtime.law.TrimSchedule` gives them the trim attitude; ``u`` likewise the pitch,
  ``theta_seen = theta + N_u / A[u, theta]``. v's ``-r u`` is taken from the reference, the turn commanded
  (``turn``: the heading reference's rate times the forward-speed reference; turn coordination as a feedforward,
  ``r u / g`` of bank in a level turn): from the measured yaw rate it fed the gusts' yaw rate into the roll the
  gains see, ``u / g`` rad per rad/s at speed, and lost control in moderate turbulence (``doc/nonlinear.md``);
* ``psi``: the gains are given the yaw rate whose linear-model heading rate is the measured one,
  ``r_seen = r + N_psi / A[psi, r]``.

Each remainder ``N`` is the term's value minus its first-order expansion about the hover trim (the operating
point the controller's state is measured from), so it is zero there with a zero Jacobian; with a trim schedule its
value at the scheduled trim attitude, which the trim map's inputs already hold, is subtracted too. Left out of the
state's remainders: the rotation terms with the fast roll and pitch rates through an attitude offset or with the
lateral velocity (``-p v`` in ``w_dot``, ``p w`` in ``v_dot``, ``r v - q w`` in ``u_dot``): cancelled a servo lag and
40 ms late, they destabilised the paper scenario on the nonlinear plant (``doc/nonlinear.md``); and ``-r u``, which
the reference gives.

The offsets reach the airframe a transport delay after the state they are computed from. The law
(:class:`heli_lmi_ros.runtime.law.ControlLaw`) therefore takes them at the state its sampled design closed loop
predicts that delay on, from the measured state, its replica of the servo and delay states and its integrators
(a Smith predictor's horizon: the commands already on their way are in the replica); without a delay, at the
measured state.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.hover import HeliModel
from heli_lmi_ros.model.trim import load_nonlinear, trim


class KinematicCompensation:
    """The offsets ``(dx, du)`` that cancel the kinematic remainders at a measured state.

    Parameters
    ----------
    model : HeliModel
        The design model: its ``B[w, col]``, ``B[r, col] / B[r, ped]``, ``A[u, theta]``, ``A[v, phi]`` and
        ``A[psi, r]`` scale the offsets.
    theta0, phi0 : float
        The hover trim's pitch and roll, rad: the state's attitude is the deviation from them.
    g : float
        Gravity, m/s^2.

    Raises
    ------
    ValueError
        A design-model entry the offsets divide by is zero (the message names it).
    """

    def __init__(self, model: HeliModel, theta0: float, phi0: float, g: float) -> None:
        k = {name: i for i, name in enumerate(model.state_names)}
        col, ped = model.input_names.index("col"), model.input_names.index("ped")
        divisors = {
            "A[u, theta]": model.A[k["u"], k["theta"]],
            "A[v, phi]": model.A[k["v"], k["phi"]],
            "A[psi, r]": model.A[k["psi"], k["r"]],
            "B[w, col]": model.B[k["w"], col],
            "B[r, ped]": model.B[k["r"], ped],
        }
        zero = [name for name, value in divisors.items() if value == 0.0]
        if zero:
            raise ValueError(f"kinematic compensation needs the design model's {zero} non-zero")
        self.k, self.col, self.ped = k, col, ped
        self.theta0, self.phi0, self.g = theta0, phi0, g
        # the trim attitude's sines and cosines, made once: every remainder is expanded about them
        self._trig0 = np.sin(theta0), np.cos(theta0), np.sin(phi0), np.cos(phi0)
        self.a_u, self.a_v, self.a_psi = divisors["A[u, theta]"], divisors["A[v, phi]"], divisors["A[psi, r]"]
        self.z_col = divisors["B[w, col]"]
        self.ped_per_col = -model.B[k["r"], col] / divisors["B[r, ped]"]
        self.n, self.m = model.A.shape[0], model.B.shape[1]

    def gravity(self, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Return gravity's body components beyond their first order about the trim, (N, 3) m/s^2.

        ``g (-sin T, cos T sin F, cos T cos F)`` at ``T = theta0 + theta``, ``F = phi0 + phi`` minus its value and
        its gradient's product at the trim; theta, phi (N,) are deviations, rad.
        """
        t0, f0, g = self.theta0, self.phi0, self.g
        st0, ct0, sf0, cf0 = self._trig0
        st, ct, sf, cf = np.sin(t0 + theta), np.cos(t0 + theta), np.sin(f0 + phi), np.cos(f0 + phi)
        return g * np.column_stack(
            [
                -(st - st0 - ct0 * theta),
                ct * sf - ct0 * sf0 + st0 * sf0 * theta - ct0 * cf0 * phi,
                ct * cf - ct0 * cf0 + st0 * cf0 * theta + ct0 * sf0 * phi,
            ]
        )

    def remainders(self, x: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        """Return the cancelled remainders ``[N_u, N_v, N_w, N_psi]`` (N, 4) of the state: m/s^2 and rad/s.

        v's ``-r u`` is not among them: :meth:`offsets` takes it from the reference.

        Parameters
        ----------
        x : ndarray, shape (N, n)
            The measured deviation from the hover trim.
        base : ndarray, shape (N, 2), optional
            Pitch and roll deviations (rad) of the trim the law already holds (a trim schedule's): gravity's
            remainder there is subtracted. None: the hover trim.
        """
        k = self.k
        u, q, r = x[:, k["u"]], x[:, k["q"]], x[:, k["r"]]
        theta, phi = x[:, k["theta"]], x[:, k["phi"]]
        grav = self.gravity(theta, phi)
        if base is not None:
            grav -= self.gravity(base[:, 0], base[:, 1])
        pitch, roll = self.theta0 + theta, self.phi0 + phi
        _, ct0, sf0, cf0 = self._trig0
        hover = (q * sf0 + r * cf0) / ct0  # its linearisation
        heading = (q * np.sin(roll) + r * np.cos(roll)) / np.cos(pitch) - hover
        return np.column_stack([grav[:, 0], grav[:, 1], grav[:, 2] + q * u, heading])

    def offsets(
        self, x: np.ndarray, base: np.ndarray | None = None, turn: np.ndarray | float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return the state offset ``dx`` (N, n) the gains see taken away and the command offset ``du`` (N, m).

        x and base as in :meth:`remainders`; ``turn`` (N,) or scalar, m/s^2: the commanded yaw rate times forward
        speed, whose ``-turn`` joins v's remainder. The gains see ``x - dx``: an offset ``-N / a`` on the state whose
        design-model entry ``a`` the remainder's rate has makes that row's ``a x_seen`` include the remainder.
        """
        rem, k = self.remainders(x, base), self.k
        rem[:, 1] -= turn
        dx, du = np.zeros((len(x), self.n)), np.zeros((len(x), self.m))
        dx[:, k["theta"]] = -rem[:, 0] / self.a_u
        dx[:, k["phi"]] = -rem[:, 1] / self.a_v
        dx[:, k["r"]] = -rem[:, 3] / self.a_psi
        du[:, self.col] = -rem[:, 2] / self.z_col
        du[:, self.ped] = self.ped_per_col * du[:, self.col]
        return dx, du


def kinematics_from_params(params: Mapping[str, Any], model: HeliModel) -> KinematicCompensation | None:
    """Return the compensation ``kinematic_compensation`` asks for (None: off), about the model file's hover trim.

    Raises
    ------
    ConfigError
        The design model ``model`` lacks an entry the offsets divide by (the message names it).
    """
    if not params["kinematic_compensation"]:
        return None
    heli = load_nonlinear(params["model_file"] or None)
    point = trim(heli, 0.0)
    k = {name: i for i, name in enumerate(model.state_names)}
    try:
        return KinematicCompensation(model, float(point.x[k["theta"]]), float(point.x[k["phi"]]), heli.g)
    except ValueError as exc:
        raise ConfigError(f"'kinematic_compensation': {exc}") from None
