"""Where each design breaks: a sweep of the closed loop over the computation delay and the encoder's resolution.

For a scenario whose ``[implementation]`` is not the ideal loop
(:meth:`~mpcsmc_cli.scenario.ImplementationParams.ideal_loop` False), :func:`run_implementation_sweep` runs
every controller once per cell of the grid

- ``delay_samples`` in 0, 1, 2, 3 (and the scenario's own delay, when it is larger), and
- ``encoder_counts`` in the scenario's resolution E, E/2 (integer division, when E >= 2), 2E and the ideal
  encoder (0); only the ideal one when the scenario's encoder is ideal,

every other key of ``[implementation]`` (velocity, current and voltage resolution, deadband, current
limit) and of the scenario as it is: the scenario's own T, a single seed (the scenario's
``disturbance.seed``). Each cell records the ISE, the chattering index mean |Δu| / (2 u_max)
(:func:`mpcsmc_cli.metrics.chattering_metrics`, the definition of the report's chattering table) and the
``[specs]`` verdict of that one run (:func:`mpcsmc_cli.specs.evaluate_specs`: a diverged run fails every
applicable spec). A single seed is a sweep, not a comparison: the report's comparison is the statistics
over seeds. ``open-loop`` is left out: its voltage does not depend on a measurement or a delay line.

The record is typed (:class:`ImplementationSweep`, :class:`SweepCell`: pydantic records), built here where it is
computed; ``report`` saves it as ``data/implementation_sweep.json`` and renders the section from that file.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

from pydantic import Field, field_validator

from mpcsmc_cli.record import Record
from mpcsmc_cli.scenario import Scenario

SWEEP_FILE = "implementation_sweep.json"
#: The delays every sweep covers [samples] (the scenario's own is added when it is larger).
SWEEP_DELAYS = (0, 1, 2, 3)


class SweepCell(Record):
    """One controller's single run at one (delay, encoder) point of the grid."""

    controller: str = Field(description="the controller's label (a --tuned row's own)")
    delay_samples: int = Field(description="the computation delay [samples]", ge=0)
    encoder_counts: int = Field(description="the encoder's resolution [counts/rev]; 0: the ideal encoder", ge=0)
    status: str = Field(description='"ok" or "diverged"')
    ISE: float | None = Field(description="the run's ISE (None: not measurable, a diverged run)")
    chattering_index: float | None = Field(description="mean |Δu| / (2 u_max) (None: a diverged run)")
    passed: bool | None = Field(description="the [specs] verdict of the run; None without specs (or none applies)")
    failed_specs: tuple[str, ...] = Field(default=(), description="the specs the run fails")

    @field_validator("ISE", "chattering_index", mode="before")
    @classmethod
    def _measurable(cls, v: Any) -> float | None:
        return _num(v)

    @field_validator("passed", mode="before")
    @classmethod
    def _verdict(cls, v: Any) -> bool | None:
        return v if isinstance(v, bool) else None


class ImplementationSweep(Record):
    """The grid, the scenario's own point on it, and one :class:`SweepCell` per controller and point."""

    scenario: str = Field(description="the scenario's name")
    T: float = Field(description="the runs' duration [s]")
    Ts: float = Field(description="the sample period [s]")
    seed: int = Field(description="the single seed of every run (the scenario's disturbance.seed)")
    delays: tuple[int, ...] = Field(description="the delays swept [samples]")
    encoders: tuple[int, ...] = Field(description="the encoder resolutions swept, the ideal (0) first, then "
                                      "descending resolution")
    scenario_delay: int = Field(description="the scenario's own delay [samples]")
    scenario_encoder: int = Field(description="the scenario's own encoder resolution (0: ideal)")
    controllers: tuple[str, ...] = Field(description="the swept controllers' labels")
    specs: dict[str, float] = Field(default_factory=dict, description="{spec: limit}; empty without [specs]")
    quantity: str = Field(default="position", description="the tracked quantity (the ISE's unit: rad² s or "
                          "(rad/s)² s)")
    cells: tuple[SweepCell, ...] = Field(description="one per controller and grid point")

    @field_validator("specs", mode="before")
    @classmethod
    def _no_specs(cls, v: Any) -> Any:
        return {} if v is None else v

    def cell(self, controller: str, delay: int, encoder: int) -> SweepCell | None:
        for c in self.cells:
            if c.controller == controller and c.delay_samples == delay and c.encoder_counts == encoder:
                return c
        return None


def _num(v: Any) -> float | None:
    """A finite number, or None (a diverged run's NaN, a missing value; a saved null)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def sweep_grid(scenario: Scenario) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(delays, encoder resolutions) of the sweep (see the module docstring); encoders ideal first, then
    from the finest to the coarsest."""
    imp = scenario.implementation
    delays = tuple(sorted({*SWEEP_DELAYS, int(imp.delay_samples)}))
    E = int(imp.encoder_counts)
    encoders = {0}
    if E > 0:
        encoders |= {E, 2 * E}
        if E >= 2:
            encoders.add(E // 2)
    return delays, (0, *sorted((e for e in encoders if e), reverse=True))


def sweep_cell(scenario: Scenario, label: str, controller: str, delay: int, encoder: int, seed: int) -> SweepCell:
    """Run ``controller`` once on ``scenario`` with the given delay and encoder (a module-level task)."""
    from mpcsmc_cli.metrics import chattering_metrics
    from mpcsmc_cli.simulation import simulate
    from mpcsmc_cli.specs import evaluate_specs, verdict

    sc = scenario.with_updates(implementation={"delay_samples": int(delay), "encoder_counts": int(encoder)})
    r = simulate(sc, controller, seed=seed)
    ok = r.status == "ok"
    ci = chattering_metrics(r.trajectory["u"], sc.simulation.Ts, sc.actuator.u_max)["chattering_index"] if ok else None
    rows = evaluate_specs(sc.specs, r.metrics, r.status)
    return SweepCell(controller=label, delay_samples=int(delay), encoder_counts=int(encoder),
                     status="ok" if ok else "diverged", ISE=_num(r.metrics.get("ISE")) if ok else None,
                     chattering_index=_num(ci), passed=verdict([row["passed"] for row in rows]),
                     failed_specs=tuple(row["spec"] for row in rows if row["passed"] is False))


def run_implementation_sweep(scenario: Scenario, controllers: Sequence[str], *,
                             variants: Mapping[str, tuple[Scenario, str]] | None = None, jobs: int = 1,
                             progress: Callable[[int, int], None] | None = None) -> ImplementationSweep:
    """The sweep of ``controllers`` (``open-loop`` dropped) over :func:`sweep_grid` (module docstring).

    ``variants``: tuned rows, label → (scenario, controller), swept on their own scenario.
    """
    from mpcsmc_cli.exec.tasks import run_tasks
    from mpcsmc_cli.specs import active_specs

    variants = dict(variants or {})
    labels = tuple(c for c in dict.fromkeys(controllers) if c != "open-loop")
    delays, encoders = sweep_grid(scenario)
    seed = int(scenario.disturbance.seed)
    tasks = []
    for label in labels:
        sc, ctrl = variants.get(label, (scenario, label))
        for e in encoders:
            for d in delays:
                tasks.append((sweep_cell, (sc, label, ctrl, d, e, seed)))
    cells = run_tasks(tasks, jobs=jobs, progress=progress)
    imp = scenario.implementation
    return ImplementationSweep(scenario=scenario.name, T=float(scenario.simulation.T),
                               Ts=float(scenario.simulation.Ts), seed=seed, delays=delays, encoders=encoders,
                               scenario_delay=int(imp.delay_samples), scenario_encoder=int(imp.encoder_counts),
                               controllers=labels, specs=active_specs(scenario.specs), cells=tuple(cells),
                               quantity=scenario.reference.quantity)
