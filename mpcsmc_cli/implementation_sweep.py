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

The record is typed (:class:`ImplementationSweep`, :class:`SweepCell`), built here where it is computed;
``report`` saves it as ``data/implementation_sweep.json`` and renders the section from that file.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Callable, Mapping, Sequence

from mpcsmc_cli.scenario import Scenario

SWEEP_FILE = "implementation_sweep.json"
#: The delays every sweep covers [samples] (the scenario's own is added when it is larger).
SWEEP_DELAYS = (0, 1, 2, 3)


@dataclass(frozen=True)
class SweepCell:
    """One controller's single run at one (delay, encoder) point of the grid."""

    controller: str
    delay_samples: int
    encoder_counts: int  # 0: the ideal encoder
    status: str  # "ok" or "diverged"
    ISE: float | None  # None: not measurable (a diverged run)
    chattering_index: float | None
    passed: bool | None  # the [specs] verdict of the run; None without specs (or none applies)
    failed_specs: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["failed_specs"] = list(self.failed_specs)
        return d

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> "SweepCell":
        return cls(controller=str(obj["controller"]), delay_samples=int(obj["delay_samples"]),
                   encoder_counts=int(obj["encoder_counts"]), status=str(obj["status"]),
                   ISE=_num(obj.get("ISE")), chattering_index=_num(obj.get("chattering_index")),
                   passed=obj.get("passed") if isinstance(obj.get("passed"), bool) else None,
                   failed_specs=tuple(str(s) for s in obj.get("failed_specs") or ()))


@dataclass(frozen=True)
class ImplementationSweep:
    """The grid, the scenario's own point on it, and one :class:`SweepCell` per controller and point."""

    scenario: str
    T: float
    Ts: float
    seed: int
    delays: tuple[int, ...]
    encoders: tuple[int, ...]  # descending resolution, the ideal (0) first
    scenario_delay: int
    scenario_encoder: int
    controllers: tuple[str, ...]
    specs: Mapping[str, float]  # {spec: limit}; empty without [specs]
    cells: tuple[SweepCell, ...]
    quantity: str = "position"  # the tracked quantity (the ISE's unit: rad² s or (rad/s)² s)

    def cell(self, controller: str, delay: int, encoder: int) -> SweepCell | None:
        for c in self.cells:
            if c.controller == controller and c.delay_samples == delay and c.encoder_counts == encoder:
                return c
        return None

    def to_json(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "T": self.T, "Ts": self.Ts, "seed": self.seed,
                "delays": list(self.delays), "encoders": list(self.encoders),
                "scenario_delay": self.scenario_delay, "scenario_encoder": self.scenario_encoder,
                "controllers": list(self.controllers), "specs": dict(self.specs),
                "quantity": self.quantity, "cells": [c.to_json() for c in self.cells]}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> "ImplementationSweep":
        """The sweep of a saved ``implementation_sweep.json`` (KeyError/TypeError/ValueError when malformed)."""
        return cls(scenario=str(obj["scenario"]), T=float(obj["T"]), Ts=float(obj["Ts"]), seed=int(obj["seed"]),
                   delays=tuple(int(d) for d in obj["delays"]), encoders=tuple(int(e) for e in obj["encoders"]),
                   scenario_delay=int(obj["scenario_delay"]), scenario_encoder=int(obj["scenario_encoder"]),
                   controllers=tuple(str(c) for c in obj["controllers"]),
                   specs={str(k): float(v) for k, v in (obj.get("specs") or {}).items()},
                   cells=tuple(SweepCell.from_json(c) for c in obj["cells"]),
                   quantity=str(obj.get("quantity", "position")))


def _num(v: Any) -> float | None:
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
