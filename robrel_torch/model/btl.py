"""Bradley-Terry (BTL) feedback as constraint rows (table 1 of the paper, with a temperature).

A BTL comparison says that a judge prefers ``omega1`` to ``omega2`` with probability

    q = exp(G1 / beta) / (exp(G1 / beta) + exp(G2 / beta)),   i.e.   G1 - G2 = beta * logit(q),

with ``G_i = G(omega_i; r)`` (trajectories) or ``J^{pi_i}(r)`` (policies) and temperature
``beta > 0``.  When ``q`` is estimated (``q_hat`` from finitely many labels) the feedback is the
band ``|G1 - G2 - beta * logit(q_hat)| <= tau``.  Writing ``c = beta * logit(q)`` and
``D = G1 - G2``, a band is two linear rows of the existing blocks (``G(rejected) -
G(preferred) <= t``):

- ``lower`` (``D >= c - tau``): preferred ``omega1``, rejected ``omega2``, ``t = tau - c``;
- ``upper`` (``D <= c + tau``): preferred ``omega2``, rejected ``omega1``, ``t = tau + c``.

``tau = 0`` is the equality ``D = c`` (``q = 0.5``: a tie, ``G1 = G2``).  An equality holds
strictly for no reward, so a feasible set with one has Slater slack 0: the exact LP is fine,
the guarantees of PDSM do not apply (a :class:`~robrel_torch.errors.SlaterWarning` says so).

The tolerance from ``n`` labels (:func:`hoeffding_tolerance`): with probability at least
``1 - delta`` (``delta = 1 - confidence``), Hoeffding's inequality gives
``|q_hat - q| <= eps = sqrt(log(2 / delta) / (2 n))``.  ``logit`` is increasing, so
``beta logit(q)`` lies in ``[beta logit(q_hat - eps), beta logit(q_hat + eps)]``; both ends (and
``q_hat``) are clipped to ``[clip, 1 - clip]`` first, which assumes ``clip <= q <= 1 - clip``,
i.e. ``|D| <= beta logit(1 - clip)`` (harmless when that exceeds the largest possible ``|D|``,
e.g. ``H (upper - lower)`` for a tabular box: take ``clip <= sigmoid(-H (upper - lower) / beta)``).
``tau`` is the larger distance from ``beta logit(q_hat)`` to the two ends, so the symmetric band
contains the whole interval: the band holds for the true reward with probability ``>= 1 - delta``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from ..errors import InputDataError, SlaterWarning
from .feedback import PolicyComparison, Trajectory, TrajectoryComparison, TrajectoryComparisons
from .tensor_input import as_tensor, is_real

__all__ = ["BTL_SIDES", "btl_offset", "btl_thresholds", "band_labels", "hoeffding_tolerance", "label_band",
           "BTLTrajectoryComparison", "BTLPolicyComparison", "btl_trajectory_rows", "warn_equalities"]

#: The two rows of a band, in this order: ``D >= c - tau`` and ``D <= c + tau``.
BTL_SIDES = ("lower", "upper")


def _check_temperature(temperature: object, name: str = "BTL") -> float:
    try:
        if isinstance(temperature, (bool, str, bytes)):
            raise TypeError
        beta = float(temperature)  # type: ignore[arg-type]
    except (TypeError, ValueError, RuntimeError):
        raise InputDataError(f"{name}: temperature must be a positive number, got {temperature!r}") from None
    if not (math.isfinite(beta) and beta > 0):
        raise InputDataError(f"{name}: temperature must be a positive finite number, got {beta}")
    return beta


def _check_probability(probability: object, name: str) -> Tensor:
    q = as_tensor(probability, f"{name}: probability", torch.float64).reshape(-1)
    bad = ~(torch.isfinite(q) & (q > 0) & (q < 1))
    if bool(bad.any()):
        i = int(bad.nonzero()[0])
        v = float(q[i])
        hint = " (a certain preference is a hard comparison: write it without a probability)" if v in (0.0, 1.0) else ""
        where = name if q.numel() == 1 else f"{name} {i + 1}"
        raise InputDataError(f"{where}: probability must be strictly between 0 and 1, got {v}{hint}")
    return q


def _scalar_probability(probability: object, name: str) -> float:
    """One probability strictly between 0 and 1 (:func:`_check_probability`), as a float."""
    q = _check_probability(probability, name)
    if q.numel() != 1 or isinstance(probability, bool):
        raise InputDataError(f"{name}: probability must be one number, got {probability!r}")
    return float(q[0])


def _check_tolerance(tolerance: object, m: int, name: str) -> Tensor:
    tau = as_tensor(tolerance, f"{name}: tolerance", torch.float64).reshape(-1)
    if tau.numel() == 1:
        tau = tau.expand(m)
    if tau.shape != (m,):
        raise InputDataError(f"{name}: tolerance must be a number or have shape ({m},), got {tuple(tau.shape)}")
    bad = ~(torch.isfinite(tau) & (tau >= 0))
    if bool(bad.any()):
        i = int(bad.nonzero()[0])
        where = name if m == 1 else f"{name} {i + 1}"
        raise InputDataError(f"{where}: tolerance must be a finite number >= 0, got {float(tau[i])}")
    return tau


def btl_offset(probability: Tensor | float, temperature: float = 1.0) -> Tensor:
    """``c = beta * logit(q)`` ``(m,)`` float64 for probabilities ``q (m,)`` strictly between 0 and 1."""
    beta = _check_temperature(temperature)
    q = _check_probability(probability, "BTL comparison")
    return beta * torch.logit(q)


def btl_thresholds(probability: Tensor | float, temperature: float = 1.0,
                   tolerance: Tensor | float = 0.0) -> tuple[Tensor, Tensor]:
    """Thresholds ``(t_lower, t_upper)``, each ``(m,)`` float64, of the two rows of each band:
    ``t_lower = tau - c`` (row ``G(rejected) - G(preferred) <= t``) and ``t_upper = tau + c`` (the
    reversed row), ``c = beta logit(q)``."""
    c = btl_offset(probability, temperature)
    tau = _check_tolerance(tolerance, c.shape[0], "BTL comparison")
    return tau - c, tau + c


def band_labels(label: str) -> tuple[str, str]:
    """The labels of a band's two rows: ``"LABEL (BTL lower)"``, ``"LABEL (BTL upper)"``."""
    return tuple(f"{label} (BTL {side})" for side in BTL_SIDES)  # type: ignore[return-value]


def warn_equalities(count: int, where: str, stacklevel: int = 3) -> None:
    """A :class:`SlaterWarning` that ``count`` BTL rows (``where``) are equalities (``tau = 0``)."""
    if count:
        warnings.warn(f"{where}: {count} BTL comparison(s) with tolerance 0 are equalities "
                      "G1 - G2 = beta logit(q): no reward satisfies them strictly (Slater slack 0), so the "
                      "guarantees of PDSM do not apply (the exact LP is fine); give a tolerance > 0 for a band",
                      SlaterWarning, stacklevel=stacklevel)


def _per_item(labels: Tensor, m: int, where: str) -> Tensor:
    """Label counts ``(m,)``: one per item, or one number for all."""
    n = labels.reshape(-1)
    if n.shape[0] not in (1, m):
        raise InputDataError(f"{where}: labels must be one count, or one per item ({m}), got {n.shape[0]} values")
    return n.expand(m)


def hoeffding_tolerance(probability: Tensor | float, labels: Tensor | int, *, confidence: float = 0.95,
                        temperature: float = 1.0, clip: float = 1e-6) -> Tensor:
    """The band half-width ``tau (m,)`` for ``q_hat (m,)`` estimated from ``labels (m,)`` labels each (module docstring).

    ``tau = beta * max(logit(hi) - logit(q_c), logit(q_c) - logit(lo))`` with ``q_c = clip(q_hat)``,
    ``lo, hi = clip(q_hat -+ sqrt(log(2 / (1 - confidence)) / (2 n)))``, clipped to ``[clip, 1 - clip]``.
    """
    beta = _check_temperature(temperature)
    if not (is_real(confidence) and 0.0 < confidence < 1.0):
        raise InputDataError(f"hoeffding_tolerance: confidence must be in (0, 1), got {confidence!r}")
    if not (is_real(clip) and 0.0 < clip < 0.5):
        raise InputDataError(f"hoeffding_tolerance: clip must be in (0, 0.5), got {clip!r}")
    q = as_tensor(probability, "hoeffding_tolerance: q_hat", torch.float64).reshape(-1)
    n = _per_item(as_tensor(labels, "hoeffding_tolerance: labels", torch.float64), q.shape[0], "hoeffding_tolerance")
    if bool(((q < 0) | (q > 1) | ~torch.isfinite(q)).any()):
        raise InputDataError("hoeffding_tolerance: q_hat must be frequencies in [0, 1]")
    if bool(((n < 1) | (n != n.round())).any()):
        raise InputDataError("hoeffding_tolerance: label counts must be integers >= 1")
    eps = torch.sqrt(math.log(2.0 / (1.0 - float(confidence))) / (2.0 * n))
    qc = q.clamp(clip, 1 - clip)
    lo, hi = (q - eps).clamp(clip, 1 - clip), (q + eps).clamp(clip, 1 - clip)
    return beta * torch.maximum(torch.logit(hi) - torch.logit(qc), torch.logit(qc) - torch.logit(lo))


def label_band(wins: Tensor | int, labels: Tensor | int, *, confidence: float = 0.95, temperature: float = 1.0,
               clip: float = 1e-6) -> tuple[Tensor, Tensor]:
    """``(probability, tolerance)``, each ``(m,)``, of the band from ``wins (m,)`` of ``labels (m,)`` judgements
    preferring the first item: ``q_hat = wins / labels`` clipped to ``[clip, 1 - clip]`` (so that it is a
    valid BTL probability even when every label agrees) and :func:`hoeffding_tolerance`."""
    w = as_tensor(wins, "label_band: wins", torch.float64).reshape(-1)
    n = _per_item(as_tensor(labels, "label_band: labels", torch.float64), w.shape[0], "label_band")
    if bool(((w < 0) | (w > n) | (w != w.round())).any()):
        raise InputDataError("label_band: wins must be integers between 0 and the label count")
    tau = hoeffding_tolerance(w / n, n, confidence=confidence, temperature=temperature, clip=clip)
    return (w / n).clamp(clip, 1 - clip), tau


@dataclass(frozen=True, eq=False)
class BTLTrajectoryComparison:
    """``|G(preferred) - G(rejected) - temperature * logit(probability)| <= tolerance``.

    ``probability`` is the chance that ``preferred`` is preferred (strictly between 0 and 1;
    0.5 is a tie); ``tolerance = 0`` (default) is the BTL equality.  Whole trajectories or
    segments, as :class:`~robrel_torch.model.feedback.TrajectoryComparison`.  :meth:`rows` are
    its two constraints.
    """

    preferred: Trajectory
    rejected: Trajectory
    probability: float
    temperature: float = 1.0
    tolerance: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "probability", _scalar_probability(self.probability, "BTL trajectory comparison"))
        object.__setattr__(self, "temperature", _check_temperature(self.temperature, "BTL trajectory comparison"))
        object.__setattr__(self, "tolerance", float(_check_tolerance(self.tolerance, 1, "BTL trajectory comparison")))
        TrajectoryComparison(self.preferred, self.rejected)  # the same checks as a hard comparison

    def rows(self, warn: bool = True) -> tuple[TrajectoryComparison, TrajectoryComparison]:
        """The rows ``(lower, upper)``: ``G(rej) - G(pref) <= tau - c`` and ``G(pref) - G(rej) <= tau + c``
        (``warn``: a :class:`SlaterWarning` for an equality)."""
        if warn and self.tolerance == 0.0:
            warn_equalities(1, "BTL trajectory comparison")
        lo, hi = btl_thresholds(self.probability, self.temperature, self.tolerance)
        return (TrajectoryComparison(self.preferred, self.rejected, float(lo)),
                TrajectoryComparison(self.rejected, self.preferred, float(hi)))


@dataclass(frozen=True, eq=False)
class BTLPolicyComparison:
    """``|J^preferred - J^rejected - temperature * logit(probability)| <= tolerance`` (occupancies ``(H, S, A)``)."""

    preferred_occupancy: Tensor
    rejected_occupancy: Tensor
    probability: float
    temperature: float = 1.0
    tolerance: float = 0.0

    def __post_init__(self) -> None:
        PolicyComparison(self.preferred_occupancy, self.rejected_occupancy)  # validates both occupancies
        object.__setattr__(self, "probability", _scalar_probability(self.probability, "BTL policy comparison"))
        object.__setattr__(self, "temperature", _check_temperature(self.temperature, "BTL policy comparison"))
        object.__setattr__(self, "tolerance", float(_check_tolerance(self.tolerance, 1, "BTL policy comparison")))

    def rows(self, warn: bool = True) -> tuple[PolicyComparison, PolicyComparison]:
        """The rows ``(lower, upper)``: ``J^rej - J^pref <= tau - c`` and ``J^pref - J^rej <= tau + c``
        (``warn``: a :class:`SlaterWarning` for an equality)."""
        if warn and self.tolerance == 0.0:
            warn_equalities(1, "BTL policy comparison")
        lo, hi = btl_thresholds(self.probability, self.temperature, self.tolerance)
        return (PolicyComparison(self.preferred_occupancy, self.rejected_occupancy, float(lo)),
                PolicyComparison(self.rejected_occupancy, self.preferred_occupancy, float(hi)))


def btl_trajectory_rows(pairs: TrajectoryComparisons, probability: Tensor | Sequence[float], *,
                        temperature: float = 1.0, tolerance: Tensor | float = 0.0,
                        warn: bool = True) -> TrajectoryComparisons:
    """``2 m`` rows for ``m`` BTL comparisons given as index rows: row ``2 i`` is pair ``i``'s ``lower`` row,
    ``2 i + 1`` its ``upper`` row (the pair with preferred and rejected swapped).

    ``pairs``: the ``m`` (preferred, rejected) pairs as a :class:`TrajectoryComparisons` whose
    thresholds are all 0 (a band's thresholds come from ``probability (m,)``, ``temperature`` and
    ``tolerance`` (a number or ``(m,)``)).  ``warn``: a :class:`SlaterWarning` for the equalities.
    """
    if bool((pairs.t != 0).any()):
        raise InputDataError("BTL rows: the pairs' thresholds t must be 0 (a band's thresholds come from the "
                             "probability, the temperature and the tolerance)")
    c = btl_offset(probability, temperature)
    if c.shape[0] != len(pairs):
        raise InputDataError(f"BTL rows: {c.shape[0]} probabilities for {len(pairs)} pairs")
    tau = _check_tolerance(tolerance, c.shape[0], "BTL comparison")
    lo, hi = tau - c, tau + c
    if warn:
        warn_equalities(int((tau == 0).sum()), "BTL trajectory comparisons")

    def inter(a: Tensor, b: Tensor) -> Tensor:  # rows a_0, b_0, a_1, b_1, ...
        return torch.stack([a, b], 1).reshape(-1, *a.shape[1:])

    ps, pa, rs, ra = pairs.preferred_states, pairs.preferred_actions, pairs.rejected_states, pairs.rejected_actions
    seg = {}
    if pairs.is_segments:
        seg = {"preferred_start": inter(pairs.preferred_start, pairs.rejected_start),
               "rejected_start": inter(pairs.rejected_start, pairs.preferred_start),
               "length": inter(pairs.length, pairs.length)}
    return TrajectoryComparisons(inter(ps, rs), inter(pa, ra), inter(rs, ps), inter(ra, pa), inter(lo, hi), **seg)

