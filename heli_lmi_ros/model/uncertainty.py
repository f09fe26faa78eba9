"""Uncertainty sets of the Mettler hover model: vertex models and seeded samples.

A set is a box of per-group scale factors around one or more nominal model files.  Group
``g`` with relative bound ``delta_g`` multiplies every derivative in it by one factor
``s_g in [1 - delta_g, 1 + delta_g]``; the rotor time constant is scaled through its
inverse, ``1/tau_f = s_g / tau_f0``, because (A, B) hold ``1/tau_f`` (data README section 2).

Why the vertices contain the whole set
--------------------------------------
Every entry of (A, B) is a product of at most one factor per group: plain derivatives give
``s_g p0``, flapping entries give ``s_g p0 * s_h / tau_f0``, and ``tau_f`` may not share a
group with a derivative it divides (that entry would be quadratic in one factor, and such a
group is refused).  So (A, B) is *multi-affine* in ``s`` (affine in each ``s_g`` with the
others fixed).  A multi-affine map of a box lies in the convex hull of the images of the
box's ``2^k`` vertices: fix all factors but one; the image is a segment between the images
at that factor's two ends; induct over the factors.  With several model files the set is the
convex hull of the vertex models of every file.  Hence the vertex polytope contains every
model of the set, and a common quadratic Lyapunov function of the vertex closed loops
(affine in (A, B) for fixed K) proves stability of every model in it.

The actuator's groups (:class:`~heli_lmi_ros.model.actuators.ActuatorUncertainty`: one factor on
every servo's bandwidth, the transport delay's range) are groups of the set too: each doubles the
vertex count, and a campaign sample draws them after its model factors.  They are *not* covered by
the argument above: the sampled loop is not multi-affine in a servo's omega or in a delay, so their
corners are checks of the loop that flies (:mod:`heli_lmi_ros.certify.flying`), no hull proof.

The vertex count ``n_files * 2^(k + k_a)`` (k = groups with a non-zero bound, k_a the uncertain
actuator groups) is limited to :data:`MAX_VERTICES`, so k + k_a <= 8 for one model file.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import EXACT, ActuatorModel, ActuatorUncertainty
from heli_lmi_ros.model.actuators import uncertainty_from_params as actuator_uncertainty
from heli_lmi_ros.model.hover import PARAMETER_KEYS, HeliModel, build_matrices, load_model

#: Largest number of vertex models accepted (2^8: eight uncertain groups on one model file).
MAX_VERTICES = 256
#: Derivatives that appear divided by tau_f in (A, B) (the flapping rows).
_DIVIDED_BY_TAU = frozenset({"Ab", "Ba", "Alon", "Alat", "Blon", "Blat"})

#: Default grouping (the packaged config's ``uncertainty_groups``), one factor per group.
DEFAULT_GROUPS: tuple[str, ...] = (
    "force:Xu,Xa,Yv,Yb,Za,Zb,Zw,Zr",
    "moment:Lu,Lv,Lb,Lw,Mu,Mv,Ma,Mw,Nv,Np,Nw,Nr",
    "rotor_lag:tau_f",
    "rotor_coupling:Ab,Ba",
    "cyclic:Alon,Alat,Blon,Blat",
    "collective_pedal:Zcol,Ncol,Nped",
)


@dataclass(frozen=True)
class Group:
    """One scale factor ``s in [1 - delta, 1 + delta]`` shared by ``keys``."""

    name: str
    keys: tuple[str, ...]
    delta: float


@dataclass(frozen=True)
class UncertaintySet:
    """The uncertain groups (delta > 0 only) around the nominal models.

    Attributes
    ----------
    nominals : tuple[HeliModel, ...]
        The model files spanning the set (the first is the design model).
    groups : tuple[Group, ...]
        Groups with a non-zero bound; k = len(groups).
    actuator : ActuatorUncertainty
        The actuator's uncertain groups (exact by default).
    """

    nominals: tuple[HeliModel, ...]
    groups: tuple[Group, ...]
    actuator: ActuatorUncertainty = EXACT

    @property
    def vertex_count(self) -> int:
        """Number of corners of the set: every nominal model at each of the 2^(k + k_a) corners of the box.

        :meth:`vertices` gives the ``n_files * 2^k`` vertex models; the 2^k_a actuator corners are
        :meth:`ActuatorUncertainty.corners`.
        """
        return len(self.nominals) * 2 ** (len(self.groups) + self.actuator.count)

    def scaled_params(self, nominal: HeliModel, factors: np.ndarray) -> dict[str, float]:
        """Parameters of ``nominal`` with group factors ``factors`` (k,) applied (tau_f through 1/tau_f)."""
        params = dict(nominal.params)
        for group, s in zip(self.groups, factors, strict=True):
            for key in group.keys:
                params[key] = float(params[key] / s if key == "tau_f" else params[key] * s)
        return params

    def model_at(self, nominal: HeliModel, factors: np.ndarray, name: str) -> HeliModel:
        """Build the model of ``nominal`` at group factors ``factors`` (k,)."""
        params = self.scaled_params(nominal, factors)
        A, B = build_matrices(params, nominal.g)
        return HeliModel(name=name, A=A, B=B, params=params, g=nominal.g)

    def vertices(self) -> list[HeliModel]:
        """Build the vertex models: every file at every corner of the factor box (the actuator's left out)."""
        corners = [np.array(c) for c in itertools.product(*[(1.0 - g.delta, 1.0 + g.delta) for g in self.groups])]
        out = []
        for nom in self.nominals:
            for c in corners:
                label = ",".join(f"{g.name}={s:g}" for g, s in zip(self.groups, c, strict=True))
                out.append(self.model_at(nom, c, f"{nom.name}@{label}"))
        return out

    def sample_factors(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One draw: file weights (uniform on the simplex), shape (files,), and factors (k,), uniform per group."""
        weights = rng.dirichlet(np.ones(len(self.nominals))) if len(self.nominals) > 1 else np.ones(1)
        lo = np.array([1.0 - g.delta for g in self.groups])
        hi = np.array([1.0 + g.delta for g in self.groups])
        return weights, rng.uniform(lo, hi)

    def sample(self, index: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Draw (A, B) of sample ``index`` of the seeded campaign, shapes (n, n), (n, m).

        The generator of a sample is seeded by ``(seed, index)`` alone, so a sample does
        not depend on how the sample axis is split into batches.
        """
        weights, factors = self.sample_factors(sample_rng(seed, index))
        models = [self.model_at(nom, factors, "") for nom in self.nominals]
        A = sum(w * mod.A for w, mod in zip(weights, models, strict=True))
        B = sum(w * mod.B for w, mod in zip(weights, models, strict=True))
        return A, B

    def sample_actuator(self, index: int, seed: int, nominal: ActuatorModel) -> ActuatorModel:
        """Draw the actuator of sample ``index``: from its generator, after the model's draws of :meth:`sample`.

        So a sample's model factors are the same whether the actuator groups are on or not.
        """
        rng = sample_rng(seed, index)
        self.sample_factors(rng)
        return self.actuator.draw(rng, nominal)

    def sample_model(self, index: int, seed: int) -> HeliModel:
        """Sample ``index`` as a model with parameters (one model file only: a mix of files has none)."""
        if len(self.nominals) > 1:
            raise ConfigError("a sample of several model files is a mix of (A, B) without a parameter set")
        _, factors = self.sample_factors(sample_rng(seed, index))
        return self.model_at(self.nominals[0], factors, f"{self.nominals[0].name}#sample{index}")


def sample_rng(seed: int, index: int) -> np.random.Generator:
    """Make the generator of campaign sample ``index`` (independent streams by SeedSequence entropy)."""
    return np.random.default_rng(np.random.SeedSequence([seed, index]))


def parse_groups(entries: Sequence[str], bounds: Sequence[float]) -> list[Group]:
    """Parse ``uncertainty_groups`` ("name:Key1,Key2,...") with ``uncertainty_bounds`` (1 or one per group).

    Raises
    ------
    ConfigError
        Unknown or repeated parameter, malformed entry, bound outside [0, 1) or NaN, or
        tau_f in a group with a derivative it divides.
    """
    entries = [e for e in entries if e.strip()]
    if len(bounds) not in (1, len(entries)):
        raise ConfigError(
            f"'uncertainty_bounds' must have 1 or {len(entries)} (= len(uncertainty_groups)) entries, got {len(bounds)}"
        )
    deltas = [bounds[0]] * len(entries) if len(bounds) == 1 else list(bounds)
    groups, owner, names = [], {}, set()
    for entry, delta in zip(entries, deltas, strict=True):
        name, sep, keys_text = entry.partition(":")
        name = name.strip()
        keys = tuple(k.strip() for k in keys_text.split(",") if k.strip())
        if not sep or not name or not keys:
            raise ConfigError(f"'uncertainty_groups' entry {entry!r} must be 'name:Key1,Key2,...'")
        if name in names:
            raise ConfigError(f"'uncertainty_groups' has the group name '{name}' twice")
        names.add(name)
        for key in keys:
            if key not in PARAMETER_KEYS:
                raise ConfigError(
                    f"'uncertainty_groups' group '{name}': unknown parameter '{key}'; allowed: {list(PARAMETER_KEYS)}"
                )
            if key in owner:
                raise ConfigError(f"'uncertainty_groups': parameter '{key}' is in both '{owner[key]}' and '{name}'")
            owner[key] = name
        if "tau_f" in keys and _DIVIDED_BY_TAU & set(keys):
            clash = sorted(_DIVIDED_BY_TAU & set(keys))
            raise ConfigError(
                f"'uncertainty_groups' group '{name}': tau_f may not share a factor with {clash} (entries "
                f"{clash[0]}/tau_f would be quadratic in it, not multi-affine); put tau_f in its own group"
            )
        if not (isinstance(delta, (int, float)) and math.isfinite(delta) and 0.0 <= delta < 1.0):
            raise ConfigError(
                f"'uncertainty_bounds' of group '{name}' must be a relative bound in [0, 1) (1 or more flips or "
                f"zeroes a sign), got {delta!r}"
            )
        groups.append(Group(name, keys, float(delta)))
    return groups


def uncertainty_set(
    nominal: HeliModel,
    groups: Sequence[Group],
    extra_models: Sequence[HeliModel] = (),
    actuator: ActuatorUncertainty = EXACT,
) -> UncertaintySet:
    """Build the set around ``nominal`` (and ``extra_models``); refuses more than :data:`MAX_VERTICES` vertices."""
    active = tuple(g for g in groups if g.delta > 0.0)
    uset = UncertaintySet(nominals=(nominal, *extra_models), groups=active, actuator=actuator)
    if uset.vertex_count > MAX_VERTICES:
        k = len(active) + actuator.count
        of_actuator = f", {actuator.count} of the actuator" if actuator.count else ""
        raise ConfigError(
            f"the uncertainty set has {uset.vertex_count} vertices ({len(uset.nominals)} model file(s) x 2^"
            f"{k} uncertain groups{of_actuator}); at most {MAX_VERTICES} are allowed: merge groups or drop model files"
        )
    return uset


def from_params(params: Mapping[str, Any], nominal: HeliModel | None = None) -> UncertaintySet:
    """Build the set of ``uncertainty_groups``, ``uncertainty_bounds``, ``uncertainty_model_files`` (validated).

    With the actuator groups of ``uncertainty_servo_omega`` and ``uncertainty_actuator_delay``.
    """
    nominal = nominal or load_model(params["model_file"] or None)
    groups = parse_groups(params["uncertainty_groups"], params["uncertainty_bounds"])
    extra = [load_model(f) for f in params["uncertainty_model_files"] if f]
    return uncertainty_set(nominal, groups, extra, actuator_uncertainty(params))
