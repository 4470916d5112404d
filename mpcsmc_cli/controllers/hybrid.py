"""The paper's hybrid law: u = sat(α u_MPC + (1 − α) u_SMC).

At each sample: the MPC is solved at the measured state, the sliding variable
is computed and the SMC part uses the current gain k_n, which is then advanced
(paper section 3.3). When the MPC fails and no previous plan is left, the SMC
part is applied alone: u = sat(u_SMC).
"""

from __future__ import annotations

from mpcsmc_cli.controllers.base import NAN, StepOutput
from mpcsmc_cli.controllers.mpc import MPCCore
from mpcsmc_cli.controllers.smc import AdaptiveSMC
from mpcsmc_cli.reference import ReferenceSamples
from mpcsmc_cli.scenario import PlantParams, Scenario


class Hybrid:
    name = "hybrid"

    def reset(self, scenario: Scenario, reference: ReferenceSamples) -> None:
        self.core = MPCCore(scenario, reference)
        self.smc = AdaptiveSMC()
        self.smc.reset(scenario, reference)
        self.alpha = scenario.hybrid.alpha
        self.u_max = scenario.actuator.u_max
        self._u_prev: float | None = None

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
        self._u_prev = u
        # positional, in StepOutput's field order: u, u_mpc, u_smc, s, k, fallback, solve_s, d_hat
        return StepOutput(u, u_mpc, u_smc, s, gain, fallback, elapsed, core.d_hat)

    def diagnostics(self, trajectory: dict, plant: PlantParams) -> dict:
        """V, V̇ of the SMC part and the MPC's solver statistics."""
        return {**self.smc.diagnostics(trajectory, plant), "solver_statistics": self.core.solver_statistics()}
