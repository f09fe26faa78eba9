"""What every design returns: :class:`SynthesisResult`, with its status words as an Enum.

A result is immutable: a later stage (the certificates, a gains file's re-check) returns a new one with
:func:`dataclasses.replace`.  Fields that logic reads are explicit; ``report`` holds the facts and search
traces a design reports for people (JSON, gains files), never read to decide anything.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import StrEnum
from types import MappingProxyType
from typing import Any

import numpy as np

from heli_lmi_ros.core.linalg import spd_inverse

#: Synthesis modes: the paper's LMIs as printed, or the certified designs.
MODES = ("paper", "certified")


class Status(StrEnum):
    """Status of a synthesis result (a ``str``: it compares and prints as its word)."""

    OPTIMAL = "optimal"  # paper mode, the LQI: a verified point, Hurwitz
    CERTIFIED = "certified"  # certified mode: every check the design states held
    UNCERTIFIED = "uncertified"  # a check failed (the reason names it)
    INFEASIBLE = "infeasible"
    NUMERICAL_FAILURE = "numerical_failure"
    NOT_RUN = "not_run"  # a baseline not computed (its design failed first)


#: Statuses whose gains may be used.
USABLE = frozenset({Status.OPTIMAL, Status.CERTIFIED})


def _frozen(m: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return MappingProxyType(dict(m or {}))


@dataclass(frozen=True)
class SynthesisResult:
    """Result of a synthesis run (or of loading and re-certifying a gains file).

    Attributes
    ----------
    status : Status
    reason : str
        One line a user can act on ("" when nothing failed).
    mode : {"paper", "certified", "lqi"}
    K : ndarray, shape (m, n [+ n_eta] + p) or None
        State feedback on ``x_a`` (eq. 4).
    L : ndarray, shape (m, p len(lags)) or None
        Reference feedforward (eq. 4), one block per tap.
    gamma : float or None
        The SDP's L2-gain level (the H-inf and paper designs), or the computed ``||T_rz||_inf``.
    tau1, tau2 : float or None
        S-procedure multipliers (eq. 20-24).
    X : ndarray, shape (n+p, n+p) or None
        ``P^-1``; the Lyapunov matrix is ``P = X^-1``.
    solver : str
        Solver that produced the point (or the last one tried).
    solver_status : str
        The solver's own status word(s).
    solve_time_s : float
        Wall time of all SDP solves, s.
    solves : int
        Number of SDPs solved.
    design : str or None
        ``tracking``, ``robust`` or ``lqi``; None for the H-inf and paper SDPs.
    lags : tuple of int
        The feedforward taps of L, control periods; ``(0,)``: ``L r``.
    decay_rate, authority_margin : float or None
        What the tracking, robust and LQI designs claim: ``max Re(eig) <= -decay_rate`` (1/s) and the step
        set's worst ``|u_i| <= authority_margin``.
    stage1_failed : bool
        The tracking design's stage 1 found no gain (a margin search may then go on with another weight).
    lmi_checks : mapping or None
        The SDP point's re-checked LMIs, by name (the H-inf and paper SDPs).
    report : mapping
        Facts and search traces for people (read-only).
    """

    status: Status
    reason: str
    mode: str
    K: np.ndarray | None = None
    L: np.ndarray | None = None
    gamma: float | None = None
    tau1: float | None = None
    tau2: float | None = None
    X: np.ndarray | None = None
    solver: str = ""
    solver_status: str = ""
    solve_time_s: float = 0.0
    solves: int = 0
    design: str | None = None
    lags: tuple[int, ...] = (0,)
    decay_rate: float | None = None
    authority_margin: float | None = None
    stage1_failed: bool = False
    lmi_checks: Mapping[str, Any] | None = None
    report: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", Status(self.status))
        object.__setattr__(self, "lags", tuple(int(v) for v in self.lags))
        object.__setattr__(self, "report", _frozen(self.report))

    @property
    def ok(self) -> bool:
        """Whether the gains may be used: a verified point, and in certified mode every certificate held."""
        return self.status in USABLE

    @property
    def P(self) -> np.ndarray | None:
        """The Lyapunov matrix ``P = X^-1`` (eq. 8), computed from a Cholesky factor."""
        return None if self.X is None else spd_inverse(self.X)

    @property
    def claims(self) -> dict[str, Any]:
        """The design's stated claims (those :func:`heli_lmi_ros.pipeline.assess` checks), None left out."""
        named = {"design": self.design, "decay_rate": self.decay_rate, "authority_margin": self.authority_margin}
        return {k: v for k, v in named.items() if v is not None}

    def reported(self, **entries: Any) -> SynthesisResult:
        """Return this result with ``entries`` added to its report."""
        return replace(self, report={**self.report, **entries})
