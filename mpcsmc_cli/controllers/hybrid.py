"""The paper's hybrid law: u = sat(α u_MPC + (1 − α) u_SMC).

At each sample: the MPC is solved at the measured state, the sliding variable
is computed and the SMC part uses the current gain k_n, which is then advanced
(paper section 3.3). When the MPC fails and no previous plan is left, the SMC
part is applied alone: u = sat(u_SMC). With ``implementation.current_limit`` the
result is clipped by :class:`CurrentGovernor`.
"""

from __future__ import annotations

from mpcsmc_cli.controllers.base import StepOutput, batch_ops, step_output
from mpcsmc_cli.controllers.mpc import MPCBased, release_batch
from mpcsmc_cli.controllers.smc import AdaptiveSMC
from mpcsmc_cli.reference import ReferenceSamples
from mpcsmc_cli.scenario import PlantParams, Scenario


class CurrentGovernor:
    """The hybrid's current limit (``implementation.current_limit``): its MPC part keeps |î| <= limit in
    its predictions (soft, :meth:`~mpcsmc_cli.controllers.mpc.MPCCore._limit_current`), but its SMC part
    is not told, so the blended u is then clipped to the voltages whose next current, by the model's
    electrical equation i_{k+1} = i_k + Ts (u − R i_k − K ω_k)/L at the measured state, stays within
    ±limit (and to ±u_max: the voltage limit wins where both cannot hold)."""

    def __init__(self, scenario: Scenario, n: int = 1):
        p = scenario.model_plant
        self.lim, self.u_max = scenario.implementation.current_limit, scenario.actuator.u_max
        self.R, self.K, self.gain = p.R, p.K, p.L / scenario.simulation.Ts
        self._ops = batch_ops(n)

    @staticmethod
    def of(scenario: Scenario, n: int = 1) -> "CurrentGovernor | None":
        """The governor of n runs (their values as :func:`~mpcsmc_cli.controllers.base.batch_ops` has
        them), or None without a current limit."""
        return CurrentGovernor(scenario, n) if scenario.implementation.current_limit > 0 else None

    def limit(self, u, x):
        _, omega, current = x
        base = self.R * current + self.K * omega
        lo, hi = base + self.gain * (-self.lim - current), base + self.gain * (self.lim - current)
        where = self._ops.where
        return self._ops.saturate(where(u < lo, lo, where(u > hi, hi, u)), self.u_max)


class Hybrid(MPCBased):
    name = "hybrid"

    def reset(self, scenario: Scenario, reference: ReferenceSamples, n: int = 1) -> None:
        """n runs: n MPC cores (each its own plan, warm start and observer, :class:`~mpcsmc_cli.controllers.mpc.MPCRuns`) and the SMC
        part of all of them."""
        self._reset_mpc(scenario, reference, n)
        self.smc = AdaptiveSMC()
        self.smc.reset(scenario, reference, n)
        self.alpha = scenario.hybrid.alpha
        self._governor = CurrentGovernor.of(scenario, n)

    def step(self, k: int, t: float, x, active=None) -> StepOutput:
        u_mpc, fallback, elapsed, d_hat, no_plan = self._mpc_step(k, t, x, active, self._u_prev)
        u_smc, s, gain = self.smc.control(k, x)
        u = self.alpha * u_mpc + (1.0 - self.alpha) * u_smc
        if no_plan:  # the MPC failed and no plan is left: u = sat(u_SMC) for those runs (u_mpc NaN)
            u = self._ops.put(u, no_plan, u_smc)
        u = self._saturate(u, self.u_max)
        if self._governor is not None:  # implementation.current_limit: the SMC part is not told of it
            u = self._governor.limit(u, x)
        self._u_prev = u
        # in StepOutput's field order: u, u_mpc, u_smc, s, k, fallback, solve_s, d_hat
        return step_output((u, u_mpc, u_smc, s, gain, fallback, elapsed, d_hat))

    def diagnostics(self, trajectory: dict, plant: PlantParams, b: int = 0) -> dict:
        """V, V̇ of the SMC part and run b's MPC solver statistics."""
        release_batch(self.mpc.cores)
        return {**self.smc.diagnostics(trajectory, plant), "solver_statistics": self.mpc.cores[b].solver_statistics()}
