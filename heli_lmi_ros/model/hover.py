"""Mettler-structure hover model: parameters -> (A, B), YAML loading and validation.

State and input order follow the paper (eq. 27-28)::

    x = [u v theta phi q p a b w r psi]      (11 states)
    u = [lon lat col ped]                     (4 inputs, normalised to +-1)

The flapping rows are stored in Mettler form (``tau_f * a_dot = -a - tau_f q + ...``),
so the matrix entries are the stored derivatives divided by ``tau_f``
(``doc/model/derivation.md`` section 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.paths import config_file

STATE_NAMES: tuple[str, ...] = ("u", "v", "theta", "phi", "q", "p", "a", "b", "w", "r", "psi")
INPUT_NAMES: tuple[str, ...] = ("lon", "lat", "col", "ped")

#: Every stability and control derivative of the Mettler hover structure.
PARAMETER_KEYS: tuple[str, ...] = (
    "Xu",
    "Xa",
    "Yv",
    "Yb",
    "Lu",
    "Lv",
    "Lb",
    "Lw",
    "Mu",
    "Mv",
    "Ma",
    "Mw",
    "tau_f",
    "Ab",
    "Ba",
    "Alon",
    "Alat",
    "Blon",
    "Blat",
    "Za",
    "Zb",
    "Zw",
    "Zr",
    "Zcol",
    "Nv",
    "Np",
    "Nw",
    "Nr",
    "Ncol",
    "Nped",
)

#: Top-level keys a model file may carry besides ``parameters``.
_TOP_LEVEL_KEYS = frozenset({"model", "description", "units", "g", "parameters", "physical"})


@dataclass(frozen=True)
class HeliModel:
    """A linear hover model ``x_dot = A x + B u`` (paper eq. 1, 26).

    Attributes
    ----------
    name : str
        Model identifier from the file.
    A : ndarray, shape (11, 11)
        State matrix, SI units (m, s, rad).
    B : ndarray, shape (11, 4)
        Input matrix per unit normalised command.
    params : dict[str, float]
        The derivatives the matrices were built from.
    g : float
        Gravity, m/s^2.
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    params: dict[str, float]
    g: float

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the 11 states, in matrix order (eq. 27)."""
        return STATE_NAMES

    @property
    def input_names(self) -> tuple[str, ...]:
        """Names of the 4 inputs, in matrix order (eq. 28)."""
        return INPUT_NAMES


def default_model_path() -> Path:
    """Path of the packaged default model (Raptor 90 SE-class, derived values)."""
    return config_file("raptor90se_hover.yaml")


def _number(value: Any, field: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{source}: '{field}' must be a finite number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{source}: '{field}' must be a finite number, got {value!r}")
    return float(value)


def build_matrices(params: dict[str, float], g: float) -> tuple[np.ndarray, np.ndarray]:
    """Assemble A and B from the Mettler derivatives.

    Parameters
    ----------
    params : dict[str, float]
        Every key of :data:`PARAMETER_KEYS`; ``tau_f`` in s, must be > 0.
    g : float
        Gravity, m/s^2.

    Returns
    -------
    A : ndarray, shape (11, 11)
    B : ndarray, shape (11, 4)
    """
    p = params
    if p["tau_f"] <= 0.0:
        raise ConfigError(f"'tau_f' must be > 0 s, got {p['tau_f']!r}")
    i = {name: k for k, name in enumerate(STATE_NAMES)}
    A = np.zeros((11, 11))
    B = np.zeros((11, 4))
    tf = p["tau_f"]
    A[i["u"], [i["u"], i["theta"], i["a"]]] = [p["Xu"], -g, p["Xa"]]
    A[i["v"], [i["v"], i["phi"], i["b"]]] = [p["Yv"], g, p["Yb"]]
    A[i["theta"], i["q"]] = 1.0
    A[i["phi"], i["p"]] = 1.0
    A[i["q"], [i["u"], i["v"], i["a"], i["w"]]] = [p["Mu"], p["Mv"], p["Ma"], p["Mw"]]
    A[i["p"], [i["u"], i["v"], i["b"], i["w"]]] = [p["Lu"], p["Lv"], p["Lb"], p["Lw"]]
    # Mettler flapping rows divided by tau_f (data README section 2).
    A[i["a"], [i["q"], i["a"], i["b"]]] = [-1.0, -1.0 / tf, p["Ab"] / tf]
    A[i["b"], [i["p"], i["a"], i["b"]]] = [-1.0, p["Ba"] / tf, -1.0 / tf]
    A[i["w"], [i["a"], i["b"], i["w"], i["r"]]] = [p["Za"], p["Zb"], p["Zw"], p["Zr"]]
    A[i["r"], [i["v"], i["p"], i["w"], i["r"]]] = [p["Nv"], p["Np"], p["Nw"], p["Nr"]]
    A[i["psi"], i["r"]] = 1.0
    B[i["a"], :2] = [p["Alon"] / tf, p["Alat"] / tf]
    B[i["b"], :2] = [p["Blon"] / tf, p["Blat"] / tf]
    B[i["w"], 2] = p["Zcol"]
    B[i["r"], 2:] = [p["Ncol"], p["Nped"]]
    return A, B


def parse_model(data: Any, source: str = "<model>") -> HeliModel:
    """Validate a model mapping (the YAML format of ``config/raptor90se_hover.yaml``).

    Raises
    ------
    ConfigError
        On a missing, unknown, non-numeric or non-finite key, naming it and ``source``.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a model file must be a mapping, got {type(data).__name__}")
    unknown = sorted(set(data) - _TOP_LEVEL_KEYS)
    if unknown:
        raise ConfigError(f"{source}: unknown top-level key(s) {unknown}; allowed: {sorted(_TOP_LEVEL_KEYS)}")
    if "parameters" not in data or not isinstance(data["parameters"], dict):
        raise ConfigError(f"{source}: missing mapping 'parameters'")
    g = _number(data.get("g", 9.81), "g", source)
    if g <= 0.0:
        raise ConfigError(f"{source}: 'g' must be > 0 m/s^2, got {g}")
    raw = data["parameters"]
    missing = [k for k in PARAMETER_KEYS if k not in raw]
    if missing:
        raise ConfigError(f"{source}: missing parameter(s) {missing}")
    extra = sorted(set(raw) - set(PARAMETER_KEYS))
    if extra:
        raise ConfigError(f"{source}: unknown parameter(s) {extra}; allowed: {list(PARAMETER_KEYS)}")
    params: dict[str, float] = {}
    for key in PARAMETER_KEYS:
        entry = raw[key]
        value = entry.get("value") if isinstance(entry, dict) else entry
        params[key] = _number(value, f"parameters.{key}", source)
    try:
        A, B = build_matrices(params, g)
    except ConfigError as exc:
        raise ConfigError(f"{source}: parameters.{exc}") from None
    return HeliModel(name=str(data.get("model", Path(source).stem)), A=A, B=B, params=params, g=g)


def load_model(path: str | Path | None = None) -> HeliModel:
    """Load and validate a model YAML file (the packaged default when ``path`` is None)."""
    path = Path(path) if path is not None else default_model_path()
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read model file ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    return parse_model(data, str(path))
