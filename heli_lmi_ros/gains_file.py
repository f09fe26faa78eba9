"""Gains files: K, L and their certificates as YAML a person can review, and loading them under checks.

``heli-lmi synth --out FILE`` writes one (:func:`write_gains_file`); ``synthesis_node`` with
``gains_file: FILE`` and ``heli-lmi synth --gains-file FILE`` load one (:func:`load_gains_file`)
instead of solving.  A file reads well in a diff: fixed key order, one matrix row per line keyed by
its name (K and L by input, X by state; the columns are ``state_names`` / ``reference_names``),
floats written as ``repr`` (they read back bit for bit), plain YAML (no tags, no aliases), nothing
that changes from run to run (no times, no dates)::

    format: heli_lmi_ros gains file 1
    status: certified
    mode: certified
    design: tracking
    state_names: [u, v, theta, phi, q, p, a, b, w, r, psi, int_u, int_v, int_w, int_psi]
    input_names: [lon, lat, col, ped]
    reference_names: [u, v, w, psi]
    K:
      lon: [-0.1092875313470131, 0.0033418921130785627, ...]
      ...
    gains_sha256: 5d0c...         # K, L, X, gamma, tau1, tau2, mode and claims
    model: {name: ..., sha256: ...}
    actuators: {sha256: ..., servo_omega: [...], ...}
    design_parameters: {...}      # the validated synthesis parameters the file was made with
    certificates: {...}           # every certificate as computed when the file was written

Loading refuses, with one line naming the file and the field, a file that is not valid YAML, lacks
a key, has the wrong names or shapes for the configured design, a non-finite number, numbers edited
after it was sealed (``gains_sha256``), or was made for another model or actuator model (control
rate included: it sets the computation delay).  Then every certificate is computed again from K
and L on the configured model and loop (:func:`heli_lmi_ros.design.certify_gains`); the stored
certificates are only a record for the reviewer.  No SDP is solved for the nominal designs (the
robust design's vertex certificates include the quadratic-stability analysis SDP).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from heli_lmi_ros import actuators
from heli_lmi_ros.actuators import ActuatorModel
from heli_lmi_ros.design import Design, certify_gains
from heli_lmi_ros.errors import ConfigError, yaml_error_line
from heli_lmi_ros.model import HeliModel
from heli_lmi_ros.paths import write_new_file
from heli_lmi_ros.synthesis import MODES, Gains

FORMAT = "heli_lmi_ros gains file 1"

#: The parameters a file records as ``design_parameters`` (those of the design, its loop and its checks).
DESIGN_PARAMETERS: tuple[str, ...] = (
    "model_file",
    "mode",
    "tau1",
    "tau1_min",
    "tau1_max",
    "invariant_scale",
    "lambda_split",
    "reference_bounds",
    "tracked_states",
    "error_weight",
    "integral_weight",
    "control_weight",
    "solver",
    "design",
    "authority_margin",
    "integral_weight_search",
    "reference_omega",
    "servo_omega",
    "servo_damping",
    "servo_rate_limit",
    "actuator_delay",
    "computation_delay",
    "control_rate",
    "control_trigger",
    "margin_gain_db",
    "margin_phase_deg",
    "margin_disk_gain_db",
    "margin_delay",
    "uncertainty_groups",
    "uncertainty_bounds",
    "uncertainty_model_files",
)

#: Top-level keys, in file order.  Every one is required; ``gains_sha256`` seals the first group.
KEYS: tuple[str, ...] = (
    "format",
    "status",
    "reason",
    "mode",
    "design",
    "state_names",
    "input_names",
    "reference_names",
    "K",
    "L",
    "gamma",
    "tau1",
    "tau2",
    "X",
    "claims",
    "gains_sha256",
    "model",
    "actuators",
    "solver",
    "solver_status",
    "design_parameters",
    "certificates",
)

#: libyaml's parser where PyYAML has it (a tenth of the pure-Python one's time), with the same safe constructor.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

#: ``Gains.extra`` entries that are timings: left out so that the same synthesis writes the same file.
_VOLATILE = frozenset({"build_time_s"})

_HEADER = """\
# heli_lmi_ros gains file (heli-lmi synth --out): u = K x_a + L r.
# K, L rows: input_names; K columns: state_names; L columns: reference_names; X = P^-1 rows, columns: state_names.
# gains_sha256 seals K, L, X, gamma, tau1, tau2, mode and claims: numbers edited by hand are refused.  Whoever
# loads this file checks model and actuator digests and computes every certificate again on their own loop.
"""


def canonical_sha256(value: Any) -> str:
    """SHA-256 of ``value`` as canonical JSON (sorted keys, no spaces; floats as repr, so exact)."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def model_digest(model: HeliModel) -> str:
    """SHA-256 of the model's ``g``, derivatives, A and B: names the model a gains file was made for."""
    return canonical_sha256({"g": model.g, "parameters": model.params, "A": model.A.tolist(), "B": model.B.tolist()})


def gains_digest(
    mode: str,
    K: np.ndarray,
    L: np.ndarray,
    X: np.ndarray | None,
    gamma: float,
    tau1: float | None,
    tau2: float | None,
    claims: Mapping[str, Any],
) -> str:
    """SHA-256 of everything a loaded file feeds to the certificates (``gains_sha256``)."""
    return canonical_sha256(
        {
            "mode": mode,
            "K": np.asarray(K, dtype=float).tolist(),
            "L": np.asarray(L, dtype=float).tolist(),
            "X": None if X is None else np.asarray(X, dtype=float).tolist(),
            "gamma": gamma,
            "tau1": tau1,
            "tau2": tau2,
            "claims": dict(claims),
        }
    )


def design_name(design: Design) -> str | None:
    """Name the design as ``heli-lmi synth --json`` does: tracking, robust, hinf (None: paper mode)."""
    if design.tracking is not None:
        return "robust" if design.vertices else "tracking"
    return "hinf" if design.config.mode == "certified" else None


def configured_claims(design: Design) -> dict[str, Any]:
    """Return the claims :func:`heli_lmi_ros.design.assess` reads from ``Gains.extra`` that the configuration fixes.

    A file must state the same (or none): its gains are checked against what this design claims.
    """
    if design.tracking is None:
        return {}  # the H-inf and paper designs' claims are the file's own gamma and X
    return {
        "design": design_name(design),
        "authority_margin": design.tracking.authority_margin,
        "decay_rate": design.tracking.decay_rate,
    }


def claims_of(gains: Gains) -> dict[str, Any]:
    """Return the design's stated claims and scalar facts in ``gains.extra`` (sorted): scalars, lists of numbers.

    Matrices, search traces and timings stay out; what stays is given back as ``Gains.extra`` on loading.
    """
    out = {}
    for key in sorted(gains.extra):
        value = plain(gains.extra[key])
        if key not in _VOLATILE and (_is_scalar(value) or _is_number_list(value)):
            out[key] = value
    return out


def plain(value: Any, sort_keys: bool = False) -> Any:
    """Convert numpy types, tuples and complex numbers in ``value`` to plain Python (YAML- and JSON-ready)."""
    if isinstance(value, np.ndarray):
        return plain(value.tolist(), sort_keys)
    if isinstance(value, Mapping):
        keys = sorted(value, key=str) if sort_keys else list(value)
        return {str(k): plain(value[k], sort_keys) for k in keys}
    if isinstance(value, (list, tuple)):
        return [plain(v, sort_keys) for v in value]
    if isinstance(value, (np.generic, complex)):
        value = value.item() if isinstance(value, np.generic) else value
        return [value.real, value.imag] if isinstance(value, complex) else value
    return value


def _is_scalar(v: Any) -> bool:
    return v is None or isinstance(v, (bool, int, float, str))


def _is_number_list(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


def matrix_rows(M: np.ndarray, rows: Sequence[str]) -> dict[str, list[float]]:
    """Write a matrix as ``{row name: [floats]}`` (the file's form: one row per line)."""
    M = np.asarray(M, dtype=float)
    if M.ndim != 2 or M.shape[0] != len(rows):
        raise ValueError(f"a matrix with {len(rows)} rows expected, got shape {M.shape}")
    return {name: [float(v) for v in row] for name, row in zip(rows, M, strict=True)}


def matrix_from_rows(
    value: Any, field: str, rows: Sequence[str], columns: Sequence[str], columns_name: str, source: str
) -> np.ndarray:
    """Read a ``{row name: [numbers]}`` matrix back: exactly the rows ``rows``, ``len(columns)`` finite numbers each.

    Raises
    ------
    ConfigError
        One line naming ``source``, the field and what was expected.
    """
    shape = f"{len(rows)} x {len(columns)} (rows {', '.join(rows)}; columns {columns_name})"
    if not isinstance(value, dict):
        raise ConfigError(f"{source}: '{field}' must be a {shape} mapping of rows, got {_kind(value)}")
    if set(value) != set(rows):
        missing, unknown = [r for r in rows if r not in value], [str(r) for r in value if r not in rows]
        raise ConfigError(f"{source}: '{field}' must be {shape}; missing rows {missing}, unknown rows {unknown}")
    out = np.empty((len(rows), len(columns)))
    for i, name in enumerate(rows):
        row = value[name]
        if not isinstance(row, list) or len(row) != len(columns):
            got = f"{len(row)} entries" if isinstance(row, list) else _kind(row)
            raise ConfigError(f"{source}: '{field}' must be {shape}; row '{name}' has {got}")
        for j, v in enumerate(row):
            out[i, j] = _finite(v, f"'{field}.{name}[{j}]' (column {columns[j]})", source)
    return out


def _kind(value: Any) -> str:
    return "nothing" if value is None else f"a {type(value).__name__}"


def _finite(value: Any, label: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{source}: {label} must be a finite number, got {value!r}")
    return float(value)


# -- writing --------------------------------------------------------------------------------------------------------


class _Dumper(yaml.SafeDumper):
    """Safe YAML: block mappings, lists of scalars in flow style on one line (matrix rows), no aliases."""

    def ignore_aliases(self, data: Any) -> bool:
        """Write a repeated object out again (an alias would be unreadable in a review)."""
        return True


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flow = all(not isinstance(v, (list, dict)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def dump_yaml(doc: Mapping[str, Any]) -> str:
    """``doc`` (plain Python) as the file's YAML: key order kept, no line wrapping, floats as repr."""
    return yaml.dump(dict(doc), Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=2**30)


def parse_yaml(text: str) -> Any:
    """Parse a gains file's text with the safe loader (libyaml's where present): no tags, plain Python back."""
    return yaml.load(text, Loader=_LOADER)  # a safe loader: no arbitrary objects


def gains_document(
    design: Design, gains: Gains, certificates: Mapping[str, Any] | None, params: Mapping[str, Any]
) -> dict[str, Any]:
    """Build the gains file's content (plain Python, file order) for ``gains`` of ``design`` built from ``params``."""
    s = design.system
    claims = claims_of(gains)
    K, L, X = np.asarray(gains.K, dtype=float), np.asarray(gains.L, dtype=float), gains.X
    gamma, tau1, tau2 = (None if v is None else float(v) for v in (gains.gamma, gains.tau1, gains.tau2))
    actuator = actuators.from_params(params, len(s.input_names))
    doc = {
        "format": FORMAT,
        "status": gains.status,
        "reason": gains.reason,
        "mode": gains.mode,
        "design": design_name(design),
        "state_names": list(s.state_names),
        "input_names": list(s.input_names),
        "reference_names": list(s.tracked),
        "K": matrix_rows(K, s.input_names),
        "L": matrix_rows(L, s.input_names),
        "gamma": gamma,
        "tau1": tau1,
        "tau2": tau2,
        "X": None if X is None else matrix_rows(X, s.state_names),
        "claims": claims,
        "gains_sha256": gains_digest(gains.mode, K, L, X, gamma, tau1, tau2, claims),
        "model": {"name": design.model.name, "sha256": model_digest(design.model)},
        "actuators": {"sha256": actuator.digest(), **plain(actuator.describe())},
        "solver": gains.solver,
        "solver_status": gains.solver_status,
        "design_parameters": {k: plain(params[k]) for k in DESIGN_PARAMETERS if k in params},
        "certificates": plain(certificates, sort_keys=True),
    }
    return doc


def write_gains_file(
    path: str | Path,
    design: Design,
    gains: Gains,
    certificates: Mapping[str, Any] | None,
    params: Mapping[str, Any],
    force: bool = False,
    what: str = "gains file",
) -> Path:
    """Write the gains file of usable ``gains`` atomically (see :func:`heli_lmi_ros.paths.write_new_file`).

    Parameters
    ----------
    design : Design
        The design ``gains`` were computed (and ``certificates`` computed) for, built from ``params``.
    params : mapping
        The validated parameters (:func:`heli_lmi_ros.settings.validate`); the actuator model comes from them.
    force : bool
        Replace an existing file.
    what : str
        How error messages name the path (``--out`` in the CLI).

    Raises
    ------
    ValueError
        ``gains`` are not usable (``Gains.ok``): such gains are not written.
    ConfigError
        The path is refused or cannot be written (one line).
    """
    if not gains.ok or gains.K is None or gains.L is None:
        raise ValueError(f"only usable gains are written to a gains file, got status {gains.status!r}")
    doc = gains_document(design, gains, certificates, params)
    text = _HEADER + dump_yaml(doc)
    back = parse_yaml(text)  # the text must give back the sealed numbers bit for bit
    if _sealed_digest(back, design) != doc["gains_sha256"]:
        raise RuntimeError("gains file: the YAML text does not reproduce K, L, X, gamma and claims exactly")
    return write_new_file(path, text, what, force)


def _sealed_digest(doc: Mapping[str, Any], design: Design) -> str:
    s = design.system
    K = np.array([doc["K"][r] for r in s.input_names], dtype=float)
    L = np.array([doc["L"][r] for r in s.input_names], dtype=float)
    X = None if doc["X"] is None else np.array([doc["X"][r] for r in s.state_names], dtype=float)
    return gains_digest(doc["mode"], K, L, X, doc["gamma"], doc["tau1"], doc["tau2"], doc["claims"])


# -- reading ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GainsFile:
    """A gains file whose content passed every check of :func:`read_gains_file` (not yet re-certified).

    Attributes
    ----------
    path : Path
    mode : str
    K : ndarray, shape (m, len(state_names))
    L : ndarray, shape (m, p)
    X : ndarray, shape (len(state_names),) * 2, or None
    gamma : float
    tau1, tau2 : float or None
    claims : dict
        The design's claims, merged with :func:`configured_claims` (the same where the file states them).
    solver : str
        The solver that produced the gains.
    certificates : dict or None
        The certificates as recorded when the file was written (a record; never trusted).
    """

    path: Path
    mode: str
    K: np.ndarray
    L: np.ndarray
    X: np.ndarray | None
    gamma: float
    tau1: float | None
    tau2: float | None
    claims: dict[str, Any]
    solver: str
    certificates: dict[str, Any] | None

    def gains(self) -> Gains:
        """Return the file's gains as a :class:`Gains` with status "optimal", for :func:`certify_gains` to decide."""
        return Gains(
            status="optimal",
            reason="",
            mode=self.mode,
            K=self.K.copy(),
            L=self.L.copy(),
            gamma=self.gamma,
            tau1=self.tau1,
            tau2=self.tau2,
            X=None if self.X is None else self.X.copy(),
            solver=self.solver,
            solver_status=f"from gains file {self.path}",
            extra=dict(self.claims),
        )


def read_gains_file(path: str | Path, design: Design, actuator: ActuatorModel) -> GainsFile:
    """Read and check a gains file against the configured ``design`` and ``actuator`` model; no certificate yet.

    Raises
    ------
    ConfigError
        The first problem found, in one line naming the file and the field: unreadable, not YAML, not a
        gains file, missing or unknown keys, mode or design other than configured, names other than the
        design's, another model or actuator model, wrong shapes, non-finite numbers, claims other than
        the configured ones, or numbers that no longer match ``gains_sha256``.
    """
    path = Path(path)
    src = f"gains file {path}"
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{src}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{src}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    try:
        doc = parse_yaml(text)  # the safe loader's resolver: what was written reads back as written
    except yaml.YAMLError as exc:
        raise ConfigError(f"gains file {yaml_error_line(path, exc)}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else _kind(doc)
        raise ConfigError(f"{src}: not a gains file: 'format' must be {FORMAT!r}, got {got!r}")
    missing, unknown = [k for k in KEYS if k not in doc], sorted(str(k) for k in doc if k not in KEYS)
    if missing or unknown:
        raise ConfigError(f"{src}: missing key(s) {missing}, unknown key(s) {unknown}; a gains file has {list(KEYS)}")

    s = design.system
    mode, name = doc["mode"], design_name(design)
    if mode not in MODES or mode != design.config.mode:
        raise ConfigError(f"{src}: 'mode' is {mode!r}, the configured mode is {design.config.mode!r}")
    if doc["design"] != name:
        raise ConfigError(f"{src}: 'design' is {doc['design']!r}, the configured design is {name!r}")
    for key, expected in (
        ("state_names", s.state_names),
        ("input_names", s.input_names),
        ("reference_names", s.tracked),
    ):
        if doc[key] != list(expected):
            raise ConfigError(f"{src}: '{key}' is {doc[key]!r}, the configured design has {list(expected)}")
    _check_digest(doc, "model", model_digest(design.model), f"model '{design.model.name}'", src, {})
    _check_digest(doc, "actuators", actuator.digest(), "actuator model", src, plain(actuator.describe()))

    K = matrix_from_rows(doc["K"], "K", s.input_names, s.state_names, "state_names", src)
    L = matrix_from_rows(doc["L"], "L", s.input_names, s.tracked, "reference_names", src)
    gamma = _finite(doc["gamma"], "'gamma'", src)
    tau1, tau2 = (None if doc[k] is None else _finite(doc[k], f"'{k}'", src) for k in ("tau1", "tau2"))
    X = None
    if design.tracking is None:  # the H-inf and paper designs claim E(P): X is part of the gains
        X = matrix_from_rows(doc["X"], "X", s.state_names, s.state_names, "state_names", src)
        if not np.array_equal(X, X.T) or not _positive_definite(X):
            raise ConfigError(f"{src}: 'X' must be symmetric positive definite (P = X^-1)")
    elif doc["X"] is not None:
        raise ConfigError(f"{src}: 'X' must be null for design {name!r} (it states no ellipsoid E(P))")
    claims = doc["claims"]
    if not isinstance(claims, dict) or not all(
        isinstance(k, str) and (_is_scalar(v) or _is_number_list(v)) for k, v in claims.items()
    ):
        raise ConfigError(f"{src}: 'claims' must be a mapping of names to numbers, strings or lists of numbers")
    for key, value in configured_claims(design).items():
        if key in claims and claims[key] != value:
            raise ConfigError(f"{src}: 'claims.{key}' is {claims[key]!r}, the configured design states {value!r}")
    if gains_digest(mode, K, L, X, gamma, tau1, tau2, claims) != doc["gains_sha256"]:
        raise ConfigError(
            f"{src}: 'gains_sha256' does not match K, L, X, gamma, tau1, tau2, mode and claims: the numbers were "
            "edited after the file was written; write a new file (heli-lmi synth --out)"
        )
    certificates = doc["certificates"] if isinstance(doc["certificates"], dict) else None
    solver = doc["solver"] if isinstance(doc["solver"], str) else ""
    return GainsFile(
        path, mode, K, L, X, gamma, tau1, tau2, {**claims, **configured_claims(design)}, solver, certificates
    )


def _check_digest(
    doc: Mapping[str, Any], key: str, expected: str, what: str, src: str, configured: Mapping[str, Any]
) -> None:
    """Refuse a file whose ``key.sha256`` is not ``expected``, naming the fields that differ where it can."""
    section = doc[key]
    got = section.get("sha256") if isinstance(section, dict) else None
    if got == expected:
        return
    differ = [
        f"{k} {section.get(k)!r} in the file, {v!r} configured"
        for k, v in configured.items()
        if isinstance(section, dict) and section.get(k) != v
    ]
    detail = f" ({'; '.join(differ)})" if differ else ""
    raise ConfigError(
        f"{src}: '{key}.sha256' is {str(got)[:12]}..., the configured {what} has {expected[:12]}...{detail}: "
        "the file was made for another one"
    )


def _positive_definite(X: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(X)
    except np.linalg.LinAlgError:
        return False
    return True


def load_gains_file(
    path: str | Path, design: Design, actuator: ActuatorModel, arbitrary_references: bool = False
) -> tuple[Gains, dict[str, Any]]:
    """Read a gains file (:func:`read_gains_file`), then compute every certificate again on ``design``.

    Parameters
    ----------
    design : Design
        The configured design (:func:`heli_lmi_ros.design.build_design`); nothing is solved.
    actuator : ActuatorModel
        The configured loop's actuator model (:func:`heli_lmi_ros.actuators.from_params`).
    arbitrary_references : bool
        Also run the arbitrary-reference analysis SDP (seconds; no diagnostic needs it).

    Returns
    -------
    gains : Gains
        Status as :func:`heli_lmi_ros.design.certify_gains` decides it; usable (``Gains.ok``) only if
        every certificate held (paper mode: the loop must also be Hurwitz, since no SDP point is
        re-verified).  ``reason`` names the file.
    certificates : dict
        The certificates computed now.

    Raises
    ------
    ConfigError
        The file was refused (see :func:`read_gains_file`).
    """
    loaded = read_gains_file(path, design, actuator)
    gains = loaded.gains()
    certificates = certify_gains(design, gains, arbitrary_references)
    hurwitz = certificates.get("checks", {}).get("hurwitz", {}).get("passed", False)
    if gains.mode == "paper" and not hurwitz:
        # paper mode keeps "optimal" on a failed check; a file's gains have no verified SDP point behind them
        gains.status = "uncertified"
        gains.reason = "; ".join(filter(None, ["closed loop not Hurwitz", gains.reason]))
    if gains.reason:
        gains.reason = f"gains file {loaded.path}: {gains.reason}"
    return gains, certificates
