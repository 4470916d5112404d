"""What ``simulate --json`` prints of a run (:class:`SimulateReport`), its timing typed (:class:`RunTiming`).

Kept out of :mod:`mpcsmc_cli.cli.simulate` so that the command line starts without pydantic
(``mpcsmc --help`` imports nothing heavy).
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field

from mpcsmc_cli.record import OmitNone

Number = float | int | bool | None


class SolveTimes(OmitNone):
    """Wall time of a run's per-sample solve [µs] (:func:`mpcsmc_cli.metrics.solve_time_summary`): machine-dependent."""

    median: float = Field(description="median over every sample")
    p99: float | None = Field(None, description="99th percentile (None in runs saved before it was kept)")
    max: float = Field(description="largest")
    first: float | None = Field(None, description="the first, cold, sample's (None in runs saved before it)")
    steady_median: float | None = Field(None, description="median after the first (None with one sample)")
    steady_p99: float | None = Field(None, description="99th percentile after the first")
    steady_max: float | None = Field(None, description="largest after the first")


class RunTiming(OmitNone):
    """The timing of a run as ``simulate --json`` prints it (``controller_step_us`` and ``mpc_backend``
    only where the run has them)."""

    loop_s: float = Field(description="wall time of the closed loop [s]")
    mpc_solve_us: SolveTimes | None = Field(None, description="the MPC's solve times (None without MPC)")
    controller_step_us: SolveTimes | None = Field(None, description="a timed controller's step times (dsmc)")
    mpc_backend: str | None = Field(None, description="which solve ran: c, numpy or cvxpy")

    omit_when_none: ClassVar[tuple[str, ...]] = ("controller_step_us", "mpc_backend")

    @classmethod
    def of(cls, timing: dict) -> "RunTiming":
        """The figures of a run's ``timing`` (``timing.json``) this record holds, the others left there
        (a saved run's solve times may lack the figures kept since: they are None)."""
        picked = {k: timing[k] for k in cls.model_fields if k in timing}
        for key in ("mpc_solve_us", "controller_step_us"):
            if isinstance(picked.get(key), dict):
                picked[key] = SolveTimes(**{k: v for k, v in picked[key].items() if k in SolveTimes.model_fields})
        return cls(**picked)


class SimulateReport(OmitNone):
    """What ``simulate --json`` prints: the run's deterministic part, its timing and design figures
    (``controller_info`` only where the controller reports some)."""

    scenario: str = Field(description="the scenario's name")
    controller: str = Field(description="the controller")
    seed: int = Field(description="the disturbance noise seed")
    options: dict[str, str] = Field(description="the readings of the paper the run used")
    overrides: tuple[str, ...] = Field(description="the --set strings")
    status: str = Field(description='"ok", or how the run ended')
    message: str = Field(description="why it did not complete")
    metrics: dict[str, Number | dict[str, Number]] = Field(description="metric name -> value (step: its block)")
    solver_failures: dict[str, int] = Field(description="failed MPC solves by solver status")
    timing: RunTiming = Field(description="wall times (machine-dependent)")
    controller_info: dict | None = Field(None, description="the controller's design figures (dsmc)")

    omit_when_none: ClassVar[tuple[str, ...]] = ("controller_info",)

    @classmethod
    def of(cls, result) -> "SimulateReport":
        """The report of a :class:`~mpcsmc_cli.results.SimResult`."""
        return cls(scenario=result.scenario_name, controller=result.controller, seed=result.seed,
                   options=result.readings, overrides=result.overrides, status=result.status,
                   message=result.message, metrics=result.metrics, solver_failures=result.solver_failures,
                   timing=RunTiming.of(result.timing), controller_info=result.timing.get("controller_info"))


__all__ = ["RunTiming", "SimulateReport", "SolveTimes"]
