"""The paper: its reported figures, its qualitative claims, the tolerances, and whether a scenario is it.

Kien, "Adaptive Model Predictive–Sliding Mode Control for Nonlinear DC Motor
Systems", Int J Future Eng Innov 2025, 2(6):37-43 (see the project's
paper-notes). Everything the tool compares against the paper lives here, and
:func:`verdict` is the one place that decides whether a scenario is the
paper's setup: the paper's marks (±15 V, |e| < 0.5 rad, k ≈ 35, its metric
values) are drawn and judged only where it says ``comparable``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

PAPER_SOURCE = (
    "Kien 2025, Int J Future Eng Innov 2(6):37-43, results section: hybrid ISE 806.68, IAE 82.61, "
    "ITAE 390.40; PID ISE ~1450, IAE ~125, ITAE ~680; '44.4%, 33.9%, 42.6% reduction'"
)
PAPER_VALUES = {
    "hybrid": {"ISE": 806.68, "IAE": 82.61, "ITAE": 390.40},
    "pid": {"ISE": 1450.0, "IAE": 125.0, "ITAE": 680.0},
}
"""The paper's reported metrics (the PID ones are given as "approximately")."""
PAPER_REDUCTIONS = {"ISE": 44.4, "IAE": 33.9, "ITAE": 42.6}
"""The paper's reduction of the hybrid against PID, percent."""

VALUE_TOLERANCE = 0.10
"""A reported metric is reproduced when |ours − paper| ≤ 10 % of the paper's value."""
REDUCTION_TOLERANCE_PP = 5.0
"""A reported reduction is reproduced when it is within ±5 percentage points."""
CONSISTENCY_TOLERANCE_PP = 0.1
"""The paper's reductions agree with its own values when within rounding (±0.1 pp)."""

# --- the paper's qualitative claims (its figures), and how they are judged
U_TYPICAL = 15.0
"""|u| stays "mostly within ±15 V" [V] (the paper's control-effort figure)."""
U_TYPICAL_SHARE = 0.8
"""Share of the samples within ±U_TYPICAL that counts as "mostly"."""
U_SPIKE = 20.0
"""Spikes of |u| reach ±20 V [V]."""
STEADY_STATE_ERROR = 0.5
"""The maximum "steady-state" error is below 0.5 rad [rad]."""
STEADY_STATE_AFTER = 1.0
"""The transient the steady-state claim leaves out: t < 1 s [s]."""
K_START, K_PEAK, K_PEAK_RANGE = 15.0, 35.0, (30.0, 40.0)
"""The adaptive gain rises from 15 to ≈ 35 (judged within 30..40) and falls again."""
ERROR_SPIKE = {"hybrid": 0.7, "pid": 1.2}
"""Error spikes under the disturbance [rad]: hybrid below 0.7, PID up to 1.2."""
SOLVE_TIME_S = 0.010
"""The MPC solves "in under 10 ms" [s]."""


@dataclass(frozen=True)
class PaperVerdict:
    """Whether results can be held against the paper's figures.

    Attributes
    ----------
    comparable : bool
        The scenario equals the bundled ``paper`` scenario in every key.
    differences : list of str
        ``section.key = value`` where it differs (empty when comparable).
    reason : str
        Empty when comparable, else one sentence saying why not.
    """

    comparable: bool
    differences: list[str] = field(default_factory=list)
    reason: str = ""


def differences_from_paper(scenario) -> list[str]:
    """The ``section.key = value`` entries where ``scenario`` differs from the bundled ``paper`` scenario."""
    from mpcsmc_cli.scenario import SECTIONS, load_scenario, scenario_to_dict

    ours, paper = scenario_to_dict(scenario), scenario_to_dict(load_scenario("paper"))
    return [f"{sec}.{key} = {value!r}" for sec in SECTIONS for key, value in ours[sec].items()
            if paper[sec].get(key) != value]


def verdict(scenario: Any) -> PaperVerdict:
    """Is this the paper's setup? The one decision behind every paper mark and "reproduced" verdict.

    Parameters
    ----------
    scenario : Scenario or None
        None (a saved result whose scenario cannot be read) is not comparable.
    """
    if scenario is None:
        return PaperVerdict(False, [], "the scenario of these results could not be read, so the paper's "
                                       "figures are not held against them")
    diffs = differences_from_paper(scenario)
    if not diffs:
        return PaperVerdict(True)
    return PaperVerdict(False, diffs, "this scenario is not the paper's setup (differs in " + ", ".join(diffs)
                        + "), so the paper's figures do not apply to it")


def names_the_paper(scenario: Any) -> bool:
    """Whether results are presented against the paper at all: the scenario is called ``paper``.

    The paper's table is attached to those results (then :func:`verdict` says
    whether its figures are comparable, e.g. not after ``--set simulation.T=2``);
    any other scenario gets no paper table.
    """
    return scenario is not None and getattr(scenario, "name", None) == "paper"


def paper_marks(scenario: Any) -> dict[str, Any] | None:
    """The paper's values to draw on the figures (None: not the paper's setup, draw none)."""
    if not verdict(scenario).comparable:
        return None
    return {"values": PAPER_VALUES, "u_typical": U_TYPICAL, "steady_state_error": STEADY_STATE_ERROR,
            "k_peak": K_PEAK}
