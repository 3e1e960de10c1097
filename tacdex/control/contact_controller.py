"""Contact-state controller: from estimated contact states to palm corrections, per frame.

Each sensor frame: (1) QP1 finds the equilibrium forces with maximal sticking margin given
the measured palm normal forces, on the setup's contact model with palm contacts shifted by
the estimated contact-line offset; (2) QP2 finds per-palm normal-force and angle increments
within step limits that keep the linearised balance and every cone with margin, and drive
the estimated state to the planned one: the palm re-angles against an unplanned rotation
of the contact line and squeezes harder when the estimators see slip.

Mapping of the estimate onto the planar model (per palm): the contact-line offset minus the
planned offset moves that palm's contact points along their tangent; the line angle minus
the planned angle (wrapped modulo pi) is the unplanned rotation ``delta`` of the object in
the palm, and the palm's angle target is ``-delta`` (with the object sticking, re-angling the
palm by ``-delta`` puts the object back at its planned orientation); the estimated normal
force is QP1's measured palm force (the planned force when the estimate has none); partial
or gross slip raises the force target by one step and the margin to ``slip_margin_n``.

Reliability: an invalid estimate (no contact, NaN line) makes the controller *hold* (zero
increments); an infeasible or failed QP is caught as a typed error and the previous command
is reused (*fallback*). Every such event is logged in :attr:`ContactStateController.events`
and counted in :attr:`ContactStateController.counts`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tacdex.control.contact_qp import QP2Weights, solve_qp1, solve_qp2
from tacdex.control.contact_state import ContactEstimate, PlannedContact
from tacdex.control.qp_problem import QPSolverCache
from tacdex.control.setups import DexSetup
from tacdex.errors import ConfigError, InfeasibleError, InputError, SolverError


def wrap_line_angle(angle_rad: float) -> float:
    """Wrap a contact-line angle difference to [-pi/2, pi/2) (lines are undirected)."""
    return (angle_rad + math.pi / 2) % math.pi - math.pi / 2


@dataclass(frozen=True)
class ControllerConfig:
    """Contact-state controller settings.

    Attributes:
        margin_min_n: sticking margin every contact keeps after a step (N).
        slip_margin_n: margin required on a palm's contacts while slip is seen (N).
        weights: QP2 cost weights.
    """

    margin_min_n: float = 0.02
    slip_margin_n: float = 0.2
    weights: QP2Weights = field(default_factory=QP2Weights)

    def __post_init__(self) -> None:
        for name in ("margin_min_n", "slip_margin_n"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(name, v, "a finite value >= 0 N")


@dataclass(frozen=True)
class PalmCommand:
    """Per-palm correction for one frame.

    Attributes:
        delta_normal_n: normal-force increments (N).
        delta_angle_rad: palm-angle increments (rad).
        press_delta_m: press-depth increments (m, + presses into the object).
        status: ``"ok"``, ``"hold"`` (estimate unusable) or ``"fallback"`` (QP failed).
        reason: why the status is not ``"ok"`` (empty otherwise).
    """

    delta_normal_n: np.ndarray
    delta_angle_rad: np.ndarray
    press_delta_m: np.ndarray
    status: str = "ok"
    reason: str = ""


class ContactStateController:
    """Runs QP1 + QP2 each frame for a :class:`~tacdex.control.setups.DexSetup`."""

    def __init__(self, setup: DexSetup, config: ControllerConfig | None = None) -> None:
        self.setup = setup
        self.config = config or ControllerConfig()
        p = setup.system.n_palms
        self._zero = PalmCommand(np.zeros(p), np.zeros(p), np.zeros(p))
        self._previous = self._zero
        self._cache = QPSolverCache()
        self.events: list[dict[str, object]] = []
        self.counts: dict[str, int] = {"ok": 0, "hold": 0, "fallback": 0, "slip": 0}

    def reset(self) -> None:
        """Forget the previous command, events and counts."""
        self._previous = self._zero
        self.events.clear()
        self.counts = dict.fromkeys(self.counts, 0)

    def _log(self, t_s: float, kind: str, detail: str) -> None:
        self.events.append({"t_s": float(t_s), "event": kind, "detail": detail})

    def step(
        self,
        estimates: Sequence[ContactEstimate],
        planned: Sequence[PlannedContact],
        t_s: float = 0.0,
    ) -> PalmCommand:
        """One control step from the per-palm estimates and plans (never raises on bad data)."""
        system = self.setup.system
        p = system.n_palms
        if len(estimates) != p or len(planned) != p:
            raise InputError(
                f"need {p} estimates and {p} planned contacts, got "
                f"{len(estimates)} and {len(planned)}"
            )
        bad = [j for j, e in enumerate(estimates) if not e.valid]
        if bad:
            self.counts["hold"] += 1
            self._log(t_s, "hold", f"no usable estimate for palms {bad}")
            return PalmCommand(
                np.zeros(p), np.zeros(p), np.zeros(p), "hold", f"no usable estimate for palms {bad}"
            )
        slipping = [e.slipping for e in estimates]
        if any(slipping):
            self.counts["slip"] += 1
            self._log(t_s, "slip", f"slip seen on palms {np.flatnonzero(slipping).tolist()}")
        offsets = np.zeros(system.n_contacts)
        for i, c in enumerate(system.contacts):
            if c.palm >= 0:
                offsets[i] = estimates[c.palm].offset_m - planned[c.palm].offset_m
        model = system.with_offsets(offsets)
        limits = self.setup.limits
        force = [
            e.normal_force_n if e.has_force else g.normal_force_n
            for e, g in zip(estimates, planned, strict=True)
        ]
        measured = {j: min(v, limits.normal_force_max_n) for j, v in enumerate(force)}
        angle_target = np.array(
            [
                -wrap_line_angle(e.angle_rad - g.angle_rad)
                for e, g in zip(estimates, planned, strict=True)
            ]
        )
        normal_target = np.array(
            [
                max(g.normal_force_n, v + limits.normal_step_n) if s else g.normal_force_n
                for v, g, s in zip(force, planned, slipping, strict=True)
            ]
        )
        margin = self.config.slip_margin_n if any(slipping) else self.config.margin_min_n
        try:
            eq = solve_qp1(model, measured, cache=self._cache)
            try:
                inc = solve_qp2(
                    model,
                    eq.flat,
                    limits,
                    angle_target,
                    normal_target,
                    margin,
                    self.config.weights,
                    cache=self._cache,
                )
            except InfeasibleError:
                if margin <= self.config.margin_min_n:
                    raise
                # The slip margin is out of reach within one step: take the base margin.
                inc = solve_qp2(
                    model,
                    eq.flat,
                    limits,
                    angle_target,
                    normal_target,
                    self.config.margin_min_n,
                    self.config.weights,
                    cache=self._cache,
                )
        except (InfeasibleError, SolverError) as exc:
            self.counts["fallback"] += 1
            self._log(t_s, "fallback", str(exc))
            prev = self._previous
            return PalmCommand(
                prev.delta_normal_n.copy(),
                prev.delta_angle_rad.copy(),
                prev.press_delta_m.copy(),
                "fallback",
                str(exc),
            )
        cmd = PalmCommand(inc.delta_normal_n, inc.delta_angle_rad, inc.press_delta_m)
        self.counts["ok"] += 1
        self._previous = cmd
        return cmd
