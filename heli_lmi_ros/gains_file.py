"""SynthesisResult files: K, L and their certificates as YAML a person can review, and loading them under checks.

``heli-lmi synth --out FILE`` writes one (:func:`write_gains_file`); ``synthesis_node`` with
``gains_file: FILE`` and ``heli-lmi synth --gains-file FILE`` load one (:func:`load_gains_file`)
instead of solving.  A file reads well in a diff: fixed key order, one gain per line keyed by its
input and the state or reference it multiplies (a changed gain is one changed line that names
itself), floats written as ``repr`` (they read back bit for bit), plain YAML (no tags, no aliases),
nothing that changes from run to run (no times, no dates)::

    format: heli_lmi_ros gains file 1
    status: certified
    mode: certified
    design: tracking
    state_names: [u, v, theta, phi, q, p, a, b, w, r, psi, int_u, int_v, int_w, int_psi]
    input_names: [lon, lat, col, ped]
    reference_names: [u, v, w, psi]
    feedforward_lags: [0]          # u = K x_a + sum_j L_j r_{k - lag_j}; [0] is L r
    K:
      lon:
        u: -0.1092875313470131
        ...
    L:
      lon:
        u: 0.10913213591353512     # lag 0; a lag of 2 samples would be u_k-2
        ...
    gains_sha256: 5d0c...          # seals K, L, X, gamma, tau1, tau2, mode, lags and claims
    model: {name: ..., sha256: ...}
    actuators: {sha256: ..., servo_omega: [...], ...}
    control_rate: 100.0
    design_parameters: {...}       # the validated synthesis parameters the file was made with
    certificates: {...}            # every certificate as computed when the file was written

K's columns are the design's state names (``design.system.state_names``: with a sampled design these
include its servo and delay replica states); L's are the reference names for lag 0 and
``<name>_k-<lag>`` for the other feedforward lags.

Loading refuses, with one line naming the file and the field, a file that is not valid YAML, lacks
a key, has the wrong names or shapes for the configured design, a non-finite number, numbers edited
after it was sealed (``gains_sha256``), or was made for another model, actuator model or control
rate.  Then every certificate is computed again from K and L on the configured model and loop
(:func:`heli_lmi_ros.pipeline.certify_gains`); the stored certificates are only a record for the
reviewer.  No SDP is solved for the nominal designs (the robust design's vertex certificates include
the quadratic-stability analysis SDP).
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from heli_lmi_ros.design.result import MODES, Status, SynthesisResult
from heli_lmi_ros.errors import ConfigError, yaml_error_line
from heli_lmi_ros.model import actuators
from heli_lmi_ros.model.hover import HeliModel
from heli_lmi_ros.paths import write_new_file
from heli_lmi_ros.pipeline import Design, certify_gains
from heli_lmi_ros.settings import DESIGN_PARAMS

FORMAT = "heli_lmi_ros gains file 1"

#: The parameters a file records as ``design_parameters`` (those of the design, its loop and its checks).
DESIGN_PARAMETERS: tuple[str, ...] = DESIGN_PARAMS

#: Top-level keys, in file order.  Every one is required; ``gains_sha256`` seals the gains before it.
KEYS: tuple[str, ...] = (
    "format",
    "status",
    "reason",
    "mode",
    "design",
    "state_names",
    "input_names",
    "reference_names",
    "feedforward_lags",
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
    "control_rate",
    "solver",
    "solver_status",
    "design_parameters",
    "certificates",
)

#: The file's key of the feedforward lags (samples; absent means [0], the paper's L r).
LAGS_KEY = "feedforward_lags"

#: libyaml's parser where PyYAML has it (a tenth of the pure-Python one's time), with the same safe constructor.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

#: The value types of a result's claims and report that can be claims (scalars, lists of numbers once plain).
_CLAIM_TYPES = (type(None), bool, int, float, str, np.generic, list, tuple, np.ndarray)

#: Report entries that are timings: left out so that the same synthesis writes the same file.
_VOLATILE = frozenset({"build_time_s"})

_HEADER = """\
# heli_lmi_ros gains file (heli-lmi synth --out): u = K x_a + sum_j L_j r_{k-lag_j}, lags in feedforward_lags
# ([0]: u = K x_a + L r).  K.<input>.<state> and L.<input>.<reference> are the gains, one per line; a reference
# lagged by j samples is <reference>_k-<j>.  X = P^-1: one row per state, columns state_names.
# gains_sha256 seals the gains (numbers edited by hand are refused); whoever loads this file checks the model,
# actuator model and control rate it was made for, and computes every certificate again on their own loop.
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
    lags: Sequence[int] = (0,),
) -> str:
    """SHA-256 of everything a loaded file feeds to the certificates and the controller (``gains_sha256``)."""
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
            LAGS_KEY: [int(v) for v in lags],
        }
    )


def design_name(design: Design) -> str | None:
    """Name the design as ``heli-lmi synth --json`` does: tracking, robust, hinf (None: paper mode)."""
    if design.tracking is not None:
        return "robust" if design.vertices else "tracking"
    return "hinf" if design.config.mode == "certified" else None


def state_columns(design: Design) -> tuple[str, ...]:
    """Name K's columns by the design's own states (a sampled design's include its servo and delay replicas).

    The model's states plus one integral per reference where the design's system names none.
    """
    names = getattr(design.system, "state_names", None)
    if names is None:
        names = (*design.model.state_names, *(f"int_{t}" for t in design.system.tracked))
    return tuple(names)


def reference_columns(references: Sequence[str], lags: Sequence[int]) -> tuple[str, ...]:
    """Name L's columns ``[L_0 L_1 ...]``: the references for lag 0, ``<name>_k-<lag>`` for the others."""
    return tuple(name if lag == 0 else f"{name}_k-{lag}" for lag in lags for name in references)


def configured_lags(design: Design) -> tuple[int, ...]:
    """Return the feedforward lags the configured design uses: its tracking settings' ``lags``, else (0,) (L r).

    A file's lags must be these: the controller interprets L's blocks by the configured lags.
    """
    return tuple(int(v) for v in getattr(design.tracking, "lags", (0,)))


def configured_claims(design: Design) -> dict[str, Any]:
    """Return the claims :func:`heli_lmi_ros.pipeline.assess` reads from a result that the configuration fixes.

    A file must state the same (or none): its gains are checked against what this design claims.
    """
    if design.tracking is None:
        return {}  # the H-inf and paper designs' claims are the file's own gamma and X
    return {
        "design": design_name(design),
        "authority_margin": design.tracking.authority_margin,
        "decay_rate": design.tracking.decay_rate,
    }


def claims_of(gains: SynthesisResult) -> dict[str, Any]:
    """Return the design's stated claims and the scalar facts of its report (sorted): scalars, lists of numbers.

    Matrices, search traces and timings stay out, and so do the lags (a key of their own); loading gives
    the claims back as the result's claim fields and the facts as its report.
    """
    out = {}
    entries = {**gains.report, **gains.claims}
    for key in sorted(entries):
        raw = entries[key]
        if key in _VOLATILE or key == LAGS_KEY or not isinstance(raw, _CLAIM_TYPES):
            continue  # an object (a result record, ...) is no claim, even though plain() gives its text
        value = plain(raw)
        if _is_scalar(value) or _is_number_list(value):
            out[key] = value
    return out


def plain(value: Any, sort_keys: bool = False) -> Any:
    """Convert numpy types, tuples, complex numbers and dataclasses in ``value`` to plain Python (YAML-, JSON-ready).

    Mapping keys become strings (``sort_keys``: sorted); any other object becomes its ``str``.
    """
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
    if isinstance(value, enum.Enum):  # a status word: its value, not the str subclass YAML cannot represent
        return plain(value.value, sort_keys)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return plain({f.name: getattr(value, f.name) for f in dataclasses.fields(value)}, sort_keys)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    # anything else a certificate may carry (sets, paths, enums, ...) is a record only: its text
    return str(value)


def _is_scalar(v: Any) -> bool:
    return v is None or isinstance(v, (bool, int, float, str))


def _is_number_list(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


def _kind(value: Any) -> str:
    return "nothing" if value is None else f"a {type(value).__name__}"


def _finite(value: Any, label: str, source: str) -> float:
    """``value`` as a float if it is a finite int or float (not a bool), else a one-line refusal."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    try:
        ok = ok and math.isfinite(value)
    except OverflowError:  # an int beyond the float range
        ok = False
    if not ok:
        shown = repr(value) if len(repr(value)) <= 40 else f"{repr(value)[:37]}..."
        raise ConfigError(f"{source}: {label} must be a finite number, got {shown}")
    return float(value)


# -- matrices: K and L one entry per line, X one row per line -------------------------------------------------------


def matrix_entries(M: np.ndarray, rows: Sequence[str], columns: Sequence[str]) -> dict[str, dict[str, float]]:
    """Write a matrix as ``{row name: {column name: float}}`` (the file's K and L: one gain per line)."""
    M = np.asarray(M, dtype=float)
    if M.shape != (len(rows), len(columns)):
        raise ValueError(f"a {len(rows)} x {len(columns)} matrix expected (rows {list(rows)}), got shape {M.shape}")
    return {r: {c: float(v) for c, v in zip(columns, row, strict=True)} for r, row in zip(rows, M, strict=True)}


def matrix_from_entries(
    value: Any, field: str, rows: Sequence[str], columns: Sequence[str], columns_name: str, source: str
) -> np.ndarray:
    """Read a ``{row: {column: number}}`` matrix back: exactly the named rows and columns, finite numbers.

    Raises
    ------
    ConfigError
        One line naming ``source``, the field (``K.lon.psi``) and what was expected.
    """
    shape = f"{len(rows)} x {len(columns)} (rows {', '.join(rows)}; columns {columns_name})"
    _check_names(value, field, rows, f"must be {shape}", "rows", source)
    out = np.empty((len(rows), len(columns)))
    for i, r in enumerate(rows):
        row = value[r]
        _check_names(row, f"{field}.{r}", columns, f"must have the {len(columns)} columns {columns_name}", "", source)
        for j, c in enumerate(columns):
            out[i, j] = _finite(row[c], f"'{field}.{r}.{c}'", source)
    return out


def _check_names(value: Any, field: str, names: Sequence[str], what: str, kind: str, source: str) -> None:
    if not isinstance(value, dict):
        raise ConfigError(f"{source}: '{field}' {what}, a mapping of names to values; got {_kind(value)}")
    missing = [n for n in names if n not in value]
    unknown = [str(k) for k in value if k not in names]
    if missing or unknown:
        kind = f"{kind} " if kind else ""
        raise ConfigError(f"{source}: '{field}' {what}; missing {kind}{missing}, unknown {kind}{unknown}")


def matrix_rows(M: np.ndarray, rows: Sequence[str]) -> dict[str, list[float]]:
    """Write a matrix as ``{row name: [floats]}`` (the file's X: one row per line)."""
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
    _check_names(value, field, rows, f"must be {shape}", "rows", source)
    out = np.empty((len(rows), len(columns)))
    for i, name in enumerate(rows):
        row = value[name]
        if not isinstance(row, list) or len(row) != len(columns):
            got = f"{len(row)} entries" if isinstance(row, list) else _kind(row)
            raise ConfigError(f"{source}: '{field}' must be {shape}; row '{name}' has {got}")
        for j, v in enumerate(row):
            out[i, j] = _finite(v, f"'{field}.{name}[{j}]' (column {columns[j]})", source)
    return out


def check_lags(value: Any, field: str, source: str) -> tuple[int, ...]:
    """Feedforward lags: a non-empty, strictly increasing list of integer samples starting with 0.

    Raises
    ------
    ConfigError
        One line naming ``source`` and the field.
    """
    ints = isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    if not (ints and value and value[0] == 0 and all(b > a for a, b in itertools.pairwise(value))):
        raise ConfigError(
            f"{source}: '{field}' must be a strictly increasing list of integer lags in samples starting with 0 "
            f"(e.g. [0] or [0, 1, 2]), got {value!r}"
        )
    return tuple(value)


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
    design: Design, gains: SynthesisResult, certificates: Mapping[str, Any] | None, params: Mapping[str, Any]
) -> dict[str, Any]:
    """Build the gains file's content (plain Python, file order) for ``gains`` of ``design`` built from ``params``.

    Raises
    ------
    ValueError
        K or L do not have the design's shapes (L: one block of references per feedforward lag).
    """
    s = design.system
    columns = state_columns(design)
    lags = check_lags(plain(list(gains.lags)), "lags", "gains")
    claims = claims_of(gains)
    K, L, X = np.asarray(gains.K, dtype=float), np.asarray(gains.L, dtype=float), gains.X
    gamma, tau1, tau2 = (None if v is None else float(v) for v in (gains.gamma, gains.tau1, gains.tau2))
    actuator = actuators.from_params(params, len(s.input_names))
    return {
        "format": FORMAT,
        "status": gains.status.value,
        "reason": gains.reason,
        "mode": gains.mode,
        "design": design_name(design),
        "state_names": list(columns),
        "input_names": list(s.input_names),
        "reference_names": list(s.tracked),
        LAGS_KEY: list(lags),
        "K": matrix_entries(K, s.input_names, columns),
        "L": matrix_entries(L, s.input_names, reference_columns(s.tracked, lags)),
        "gamma": gamma,
        "tau1": tau1,
        "tau2": tau2,
        "X": None if X is None else matrix_rows(X, columns),
        "claims": claims,
        "gains_sha256": gains_digest(gains.mode, K, L, X, gamma, tau1, tau2, claims, lags),
        "model": {"name": design.model.name, "sha256": model_digest(design.model)},
        "actuators": {"sha256": actuator.digest(), **plain(actuator.describe())},
        "control_rate": float(params["control_rate"]),
        "solver": gains.solver,
        "solver_status": gains.solver_status,
        "design_parameters": {k: plain(params[k]) for k in DESIGN_PARAMETERS if k in params},
        "certificates": plain(certificates, sort_keys=True),
    }


def write_gains_file(
    path: str | Path,
    design: Design,
    gains: SynthesisResult,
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
        ``gains`` are not usable (``SynthesisResult.ok``) or have the wrong shapes: such gains are not written.
    ConfigError
        The path is refused or cannot be written (one line).
    """
    if not gains.ok or gains.K is None or gains.L is None:
        raise ValueError(f"only usable gains are written to a gains file, got status {gains.status!r}")
    doc = gains_document(design, gains, certificates, params)
    text = _HEADER + dump_yaml(doc)
    # the text must give back the sealed numbers bit for bit (and pass every check of a reader on this loop)
    back = check_document(parse_yaml(text), design, params, Path(path), what)
    if (
        gains_digest(back.mode, back.K, back.L, back.X, back.gamma, back.tau1, back.tau2, doc["claims"], back.lags)
        != (doc["gains_sha256"])
    ):
        raise RuntimeError("gains file: the YAML text does not reproduce the sealed gains exactly")
    return write_new_file(path, text, what, force)


# -- reading ----------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GainsFile:
    """A gains file whose content passed every check of :func:`read_gains_file` (not yet re-certified).

    Attributes
    ----------
    path : Path
    mode : str
    K : ndarray, shape (m, len(state_names))
    L : ndarray, shape (m, p len(lags))
    lags : tuple of int
        Feedforward lags, samples (``(0,)``: L r).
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
    lags: tuple[int, ...]
    X: np.ndarray | None
    gamma: float
    tau1: float | None
    tau2: float | None
    claims: dict[str, Any]
    solver: str
    certificates: dict[str, Any] | None

    def gains(self) -> SynthesisResult:
        """Return the file's gains as a result with status "optimal", for :func:`certify_gains` to decide."""
        claims = dict(self.claims)
        return SynthesisResult(
            status=Status.OPTIMAL,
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
            design=claims.pop("design", None),
            lags=self.lags,
            decay_rate=claims.pop("decay_rate", None),
            authority_margin=claims.pop("authority_margin", None),
            report=claims,
        )


def read_gains_file(path: str | Path, design: Design, params: Mapping[str, Any]) -> GainsFile:
    """Read and check a gains file against the configured ``design`` and its loop; no certificate yet.

    Parameters
    ----------
    design : Design
        The configured design (:func:`heli_lmi_ros.pipeline.build_design` of ``params``).
    params : mapping
        The validated parameters: the actuator model and control rate the file must have been made for.

    Raises
    ------
    ConfigError
        The first problem found, in one line naming the file and the field (see :func:`check_document`),
        or the file cannot be read or is not YAML.
    """
    path = Path(path).expanduser()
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
    except RecursionError:  # a pathologically nested document
        raise ConfigError(f"{src}: not valid YAML: nested too deeply") from None
    return check_document(doc, design, params, path)


def check_document(
    doc: Any, design: Design, params: Mapping[str, Any], path: Path, what: str = "gains file"
) -> GainsFile:
    """Check a parsed gains file against the configured design and loop (the checks of :func:`read_gains_file`).

    Raises
    ------
    ConfigError
        One line starting with ``what`` and ``path`` and naming the field: not a gains file, missing or unknown keys,
        mode or design other than configured, another model, actuator model or control rate, names other
        than the design's, lags other than configured, wrong shapes, non-finite numbers, claims other
        than the configured ones, or numbers that no longer match ``gains_sha256``.
    """
    src = f"{what} {path}"
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else _kind(doc)
        raise ConfigError(f"{src}: not a gains file: 'format' must be {FORMAT!r}, got {got!r}")
    missing, unknown = [k for k in KEYS if k not in doc], sorted(str(k) for k in doc if k not in KEYS)
    if missing or unknown:
        raise ConfigError(f"{src}: missing key(s) {missing}, unknown key(s) {unknown}; a gains file has {list(KEYS)}")

    s = design.system
    mode, name = doc["mode"], design_name(design)
    if mode != design.config.mode or not isinstance(mode, str) or mode not in MODES:
        raise ConfigError(f"{src}: 'mode' is {mode!r}, the configured mode is {design.config.mode!r}")
    if doc["design"] != name:
        raise ConfigError(f"{src}: 'design' is {doc['design']!r}, the configured design is {name!r}")
    # the loop it was made for, before the names: a sampled design's states depend on it
    _check_digest(doc, "model", model_digest(design.model), f"model '{design.model.name}'", src, {})
    actuator = actuators.from_params(params, len(s.input_names))
    _check_digest(doc, "actuators", actuator.digest(), "actuator model", src, plain(actuator.describe()))
    rate = float(params["control_rate"])
    if doc["control_rate"] != rate or isinstance(doc["control_rate"], bool):
        # a sampled design's K is a gain of that period, and every certificate was computed at it
        raise ConfigError(
            f"{src}: 'control_rate' is {doc['control_rate']!r} Hz, the configured loop runs at {rate!r} Hz: "
            "the file was made for another loop"
        )
    columns = state_columns(design)
    for key, expected in (("state_names", columns), ("input_names", s.input_names), ("reference_names", s.tracked)):
        if doc[key] != list(expected):
            raise ConfigError(f"{src}: '{key}' is {doc[key]!r}, the configured design has {list(expected)}")
    lags = check_lags(doc[LAGS_KEY], LAGS_KEY, src)
    if lags != configured_lags(design):
        raise ConfigError(
            f"{src}: '{LAGS_KEY}' is {list(lags)}, the configured design has {list(configured_lags(design))}"
        )

    K = matrix_from_entries(doc["K"], "K", s.input_names, columns, "state_names", src)
    L_columns = reference_columns(s.tracked, lags)
    what = "reference_names" if lags == (0,) else f"reference_names for each of the lags {list(lags)}"
    L = matrix_from_entries(doc["L"], "L", s.input_names, L_columns, what, src)
    gamma = _finite(doc["gamma"], "'gamma'", src)
    tau1, tau2 = (None if doc[k] is None else _finite(doc[k], f"'{k}'", src) for k in ("tau1", "tau2"))
    X = None
    if design.tracking is None:  # the H-inf and paper designs claim E(P): X is part of the gains
        X = matrix_from_rows(doc["X"], "X", columns, columns, "state_names", src)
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
    if gains_digest(mode, K, L, X, gamma, tau1, tau2, claims, lags) != doc["gains_sha256"]:
        raise ConfigError(
            f"{src}: 'gains_sha256' does not match K, L, X, gamma, tau1, tau2, mode, lags and claims: the numbers "
            "were edited after the file was written; write a new file (heli-lmi synth --out)"
        )
    certificates = doc["certificates"] if isinstance(doc["certificates"], dict) else None
    solver = doc["solver"] if isinstance(doc["solver"], str) else ""
    merged = {**claims, **configured_claims(design)}
    return GainsFile(path, mode, K, L, lags, X, gamma, tau1, tau2, merged, solver, certificates)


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
    path: str | Path, design: Design, params: Mapping[str, Any], arbitrary_references: bool = False
) -> tuple[SynthesisResult, dict[str, Any]]:
    """Read a gains file (:func:`read_gains_file`), then compute every certificate again on ``design``.

    Parameters
    ----------
    design : Design
        The configured design (:func:`heli_lmi_ros.pipeline.build_design` of ``params``); nothing is solved.
    params : mapping
        The validated parameters (actuator model and control rate of the configured loop).
    arbitrary_references : bool
        Also run the arbitrary-reference analysis SDP (seconds; no diagnostic needs it).

    Returns
    -------
    gains : SynthesisResult
        Status as :func:`heli_lmi_ros.pipeline.certify_gains` decides it; usable (``SynthesisResult.ok``) only if
        every certificate held (paper mode: the loop must also be Hurwitz, since no SDP point is
        re-verified).  ``reason`` names the file.
    certificates : dict
        The certificates computed now.

    Raises
    ------
    ConfigError
        The file was refused (see :func:`check_document`), or the configured design cannot evaluate its
        gains at all.
    """
    loaded = read_gains_file(path, design, params)
    try:
        gains, certificates = certify_gains(design, loaded.gains(), arbitrary_references)
    except (ValueError, np.linalg.LinAlgError) as exc:
        # the shapes were checked against this design, so this is a design that cannot take such gains
        # (e.g. feedforward lags its certificates do not model); refused like any other bad file
        first = " ".join(str(exc).split())
        raise ConfigError(
            f"gains file {loaded.path}: the configured design cannot certify these gains ({first})"
        ) from None
    hurwitz = certificates.get("checks", {}).get("hurwitz", {}).get("passed", False)
    if gains.mode == "paper" and not hurwitz:
        # paper mode keeps "optimal" on a failed check; a file's gains have no verified SDP point behind them
        gains = dataclasses.replace(
            gains,
            status=Status.UNCERTIFIED,
            reason="; ".join(filter(None, ["closed loop not Hurwitz", gains.reason])),
        )
    if gains.reason:
        gains = dataclasses.replace(gains, reason=f"gains file {loaded.path}: {gains.reason}")
    return gains, certificates
