"""The paper's hybrid law: u = sat(α u_MPC + (1 − α) u_SMC).

At each sample: the MPC is solved at the measured state, the sliding variable
is computed and the SMC part uses the current gain k_n, which is then advanced
(paper section 3.3). When the MPC fails and no previous plan is left, the SMC
part is applied alone: u = sat(u_SMC). With ``implementation.current_limit`` the
result is clipped by :class:`CurrentGovernor`.
"""

from __future__ import annotations

import numpy as np

from mpcsmc_cli.controllers.base import NAN, BatchOutput, StepOutput, saturate, saturate_batch
from mpcsmc_cli.controllers.mpc import MPCCore, batch_cores, release_batch, solve_cores
from mpcsmc_cli.controllers.smc import AdaptiveSMC
from mpcsmc_cli.reference import ReferenceSamples
from mpcsmc_cli.scenario import PlantParams, Scenario


class CurrentGovernor:
    """The hybrid's current limit (``implementation.current_limit``): its MPC part keeps |î| <= limit in
    its predictions (soft, :meth:`~mpcsmc_cli.controllers.mpc.MPCCore._limit_current`), but its SMC part
    is not told, so the blended u is then clipped to the voltages whose next current, by the model's
    electrical equation i_{k+1} = i_k + Ts (u − R i_k − K ω_k)/L at the measured state, stays within
    ±limit (and to ±u_max: the voltage limit wins where both cannot hold)."""

    def __init__(self, scenario: Scenario):
        p = scenario.model_plant
        self.lim, self.u_max = scenario.implementation.current_limit, scenario.actuator.u_max
        self.R, self.K, self.gain = p.R, p.K, p.L / scenario.simulation.Ts

    @staticmethod
    def of(scenario: Scenario) -> "CurrentGovernor | None":
        return CurrentGovernor(scenario) if scenario.implementation.current_limit > 0 else None

    def limit(self, u: float, x) -> float:
        _, omega, current = x
        base = self.R * current + self.K * omega
        lo, hi = base + self.gain * (-self.lim - current), base + self.gain * (self.lim - current)
        u = lo if u < lo else (hi if u > hi else u)
        return saturate(u, self.u_max)

    def limit_batch(self, u: np.ndarray, X) -> np.ndarray:
        _, omega, current = X
        base = self.R * current + self.K * omega
        lo, hi = base + self.gain * (-self.lim - current), base + self.gain * (self.lim - current)
        return saturate_batch(np.where(u < lo, lo, np.where(u > hi, hi, u)), self.u_max)


class Hybrid:
    name = "hybrid"

    def reset(self, scenario: Scenario, reference: ReferenceSamples) -> None:
        self.core = MPCCore(scenario, reference)
        self.smc = AdaptiveSMC()
        self.smc.reset(scenario, reference)
        self.alpha = scenario.hybrid.alpha
        self.u_max = scenario.actuator.u_max
        self._u_prev: float | None = None
        self._governor = CurrentGovernor.of(scenario)

    def step(self, k: int, t: float, x) -> StepOutput:
        core = self.core
        if core.observer is not None:  # mpc.observer = "on"
            core.observe(t, x, self._u_prev)
        u_mpc, fallback, elapsed = core.step(k, x)
        u_smc, s, gain = self.smc.control(k, x)
        if u_mpc is None:
            u = u_smc
            u_mpc = NAN
        else:
            u = self.alpha * u_mpc + (1.0 - self.alpha) * u_smc
        u_max = self.u_max
        u = u_max if u > u_max else (-u_max if u < -u_max else u)  # saturate(u, u_max), inlined
        if self._governor is not None:  # implementation.current_limit: the SMC part is not told of it
            u = self._governor.limit(u, x)
        self._u_prev = u
        # positional, in StepOutput's field order: u, u_mpc, u_smc, s, k, fallback, solve_s, d_hat
        return StepOutput(u, u_mpc, u_smc, s, gain, fallback, elapsed, core.d_hat)

    def diagnostics(self, trajectory: dict, plant: PlantParams) -> dict:
        """V, V̇ of the SMC part and the MPC's solver statistics."""
        return {**self.smc.diagnostics(trajectory, plant), "solver_statistics": self.core.solver_statistics()}

    # -- the batch of runs (mpcsmc_cli.controllers.base): one MPCCore per run, the SMC part vectorised --

    def reset_batch(self, scenario: Scenario, reference: ReferenceSamples, n: int) -> None:
        """n runs: n MPC cores (each its own plan, warm start and observer) and one batched SMC."""
        self.cores = batch_cores(scenario, reference, n)
        self._observed = any(core.observer is not None for core in self.cores)
        self.smc = AdaptiveSMC()
        self.smc.reset_batch(scenario, reference, n)
        self.alpha = scenario.hybrid.alpha
        self.u_max = scenario.actuator.u_max
        self._u_prevs: list[float | None] = [None] * n
        self._governor = CurrentGovernor.of(scenario)

    def step_batch(self, k: int, t: float, X, active) -> BatchOutput:
        """:meth:`step` of every active run: the MPC solved per run, the SMC part for all at once."""
        u_mpc, fallback, solve_s, d_hat, no_plan = solve_cores(self.cores, k, t, X, active, self._observed,
                                                                self._u_prevs)
        u_smc, s, gain = self.smc.control_batch(k, X)
        u = self.alpha * u_mpc + (1.0 - self.alpha) * u_smc
        if no_plan:  # no plan left: u = sat(u_SMC)
            u[no_plan] = u_smc[no_plan]
        u = saturate_batch(u, self.u_max)
        if self._governor is not None:
            u = self._governor.limit_batch(u, X)
        if self._observed:
            self._u_prevs = u.tolist()
        return BatchOutput(u=u, u_mpc=u_mpc, u_smc=u_smc, s=s, k=gain, fallback=fallback, solve_s=solve_s,
                           d_hat=d_hat)

    def diagnostics_batch(self, b: int, trajectory: dict, plant: PlantParams) -> dict:
        """:meth:`diagnostics` of run b: its SMC part's V, V̇ and its MPC core's solver statistics."""
        release_batch(self.cores)
        return {**self.smc.diagnostics(trajectory, plant), "solver_statistics": self.cores[b].solver_statistics()}

