"""The typed results of ``identify`` and ``validate`` (:mod:`mpcsmc_cli.ident.fit` builds them).

Each is a :class:`~mpcsmc_cli.record.Record` whose JSON is the ``--json`` output (and the
``identify --out`` sidecar that the report reads back): field order is key order. The parts that the
JSON leaves out when they do not apply (the friction choice, the IDIM-IV and output-error
refinements, a signal the log does not have) are ``None`` here and absent from the JSON
(:class:`~mpcsmc_cli.record.OmitNone`).
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar

from pydantic import Field

from mpcsmc_cli.record import OmitNone, Record, prune_omitted


class Estimate(Record):
    """One parameter's estimate."""

    value: float = Field(description="the estimate (the log's units after --scale)")
    std: float = Field(description="its standard deviation, sqrt of the covariance's diagonal")
    ci95: tuple[float, float] = Field(description="the 95 % interval value ± t(0.975, dof) std")


class CorrelatedPair(Record):
    """Two estimates the log hardly separates (|rho| > 0.95)."""

    a: str = Field(description="the first parameter")
    b: str = Field(description="the second parameter")
    rho: float = Field(description="their correlation coefficient")


class Correlation(Record):
    """The estimates' correlation matrix."""

    names: tuple[str, ...] = Field(description="the free parameters, the matrix's rows and columns")
    matrix: tuple[tuple[float, ...], ...] = Field(description="cov_ab / (std_a std_b)")
    flagged: tuple[CorrelatedPair, ...] = Field(description="the pairs with |rho| > 0.95")


class Fits(Record):
    """Fit % per logged signal of the model's simulation from the logged input."""

    estimation: dict[str, float | None] = Field(description="on the identification's log, per signal "
                                                "(None: a constant signal)")
    validation: dict[str, float | None] | None = Field(description="on the --validate log (None without it)")


class ResidualTests(Record):
    """Whiteness and input cross-correlation of a residual against the band ±1.96/√N."""

    N: int = Field(description="residual samples", ge=0)
    band: float = Field(description="1.96 / sqrt(N)")
    lags: int = Field(description="the largest lag tested")
    autocorrelation: tuple[float, ...] = Field(description="lags 1..lags")
    cross_correlation: tuple[float, ...] = Field(description="with the input, lags -lags..lags")
    autocorrelation_outside: int = Field(description="autocorrelation lags outside the band")
    cross_correlation_outside: int = Field(description="cross-correlation lags outside the band")
    white: bool = Field(description="at most 5 % (at least 1) of the autocorrelation lags outside the band")
    independent_of_input: bool = Field(description="at most 5 % (at least 1) of the cross-correlation outside")
    feedback_max: float = Field(description="the largest positive-lag cross-correlation after prewhitening the input")


class EquationResidualTests(ResidualTests):
    """The residual tests of the inverse model's equation error, with the closed-loop indicator."""

    equation: str = Field(description="the equation whose error is tested (torque or voltage)")
    feedback_share: float = Field(description="share of the input's innovation the output explains")
    feedback_F: float = Field(description="F statistic of the 6 added output regressors")
    feedback_F_critical: float = Field(description="its 0.1 % critical value")


class SignalResidualTests(ResidualTests):
    """The residual tests of a simulated output's error (``validate``)."""

    signal: str = Field(description="the output whose error is tested")


#: The fields the identification's and the validation's log records share (declared once).
LogFile = Annotated[str, Field(description="the log's path as given")]
LogSha256 = Annotated[str, Field(description="the log file's sha256")]
LogSamples = Annotated[int, Field(description="samples on the uniform grid")]
LogTs = Annotated[float, Field(description="the sample period [s]")]


class IdentData(Record):
    """The identification's log."""

    file: LogFile
    sha256: LogSha256
    samples: LogSamples
    rows: int = Field(description="data rows read")
    Ts: LogTs
    columns: dict[str, str] = Field(description="role -> column name")


class LogInfo(Record):
    """The validation's log."""

    file: LogFile
    sha256: LogSha256
    samples: LogSamples
    Ts: LogTs


class IdimMethod(Record):
    """How the IDIM-LS estimates were computed."""

    filter: str = Field(description="the zero-phase low-pass filter")
    derivative: str = Field(description="how the derivatives are taken")
    decimation: int = Field(description="the decimation factor")
    border_dropped: int = Field(description="samples dropped at the start")
    friction_slope: float = Field(description="the tanh slope of the friction column [s/rad]")
    equations: tuple[str, ...] = Field(description="the equations used")


class FrictionChoice(Record):
    """The friction's shape chosen from the log (no --base or --fix gives it)."""

    candidates: dict[str, float | None] = Field(description="shape -> squared torque-equation residual")
    rule: str = Field(description="how the shape is chosen")
    chosen: str = Field(description="the chosen shape")


class IvMethod(Record):
    """The IDIM-IV estimates."""

    instruments: str = Field(description="what the instruments are")
    values: dict[str, float] = Field(description="parameter -> IDIM-IV estimate")


class Refinement(OmitNone):
    """The output-error refinement."""

    omit_when_none: ClassVar[tuple[str, ...]] = ("note",)

    kind: str = Field(description="speed/current output error or multiple shooting")
    outputs: tuple[str, ...] = Field(description="the simulated outputs fitted")
    values: dict[str, float] = Field(description="parameter -> refined estimate")
    improves_simulation: bool = Field(description="10 % less squared simulation error than the start")
    note: str | None = Field(default=None, description="why the refinement is only a check (multiple shooting)")


class Method(OmitNone):
    """How the estimates were obtained."""

    omit_when_none: ClassVar[tuple[str, ...]] = ("friction_model", "idim_iv", "refinement")

    idim_ls: IdimMethod = Field(description="the inverse model least squares")
    friction_model: FrictionChoice | None = Field(default=None, description="the friction's shape, when chosen")
    idim_iv: IvMethod | None = Field(default=None, description="the instrumental-variable estimates, when run")
    refinement: Refinement | None = Field(default=None, description="the output-error refinement, when run")
    estimates_from: str = Field(description="which estimates are reported: IDIM-LS, IDIM-IV or the refinement")
    simulated_samples: int = Field(description="the samples the simulation and fit % use")


class SignalSeries(Record):
    """A measured signal against the identified model's simulation (thinned for the report)."""

    t: tuple[float, ...] = Field(description="times [s]")
    measured: tuple[float, ...] = Field(description="the logged signal")
    simulated: tuple[float | None, ...] = Field(description="the simulation (None: not finite)")
    segments: int = Field(description="simulation segments (1: the whole log)")


class ResidualSeries(Record):
    """The inverse model's equation error (thinned) and its autocorrelation."""

    equation: str = Field(description="the equation")
    autocorrelation: tuple[float, ...] = Field(description="lags 1..")
    band: float = Field(description="1.96 / sqrt(N)")
    values: tuple[float | None, ...] = Field(description="the residual")


class IdentSeries(OmitNone):
    """The report's plotted data (the sidecar's ``series``)."""

    omit_when_none: ClassVar[tuple[str, ...]] = ("theta", "omega", "i")

    theta: SignalSeries | None = Field(default=None, description="position [rad], when logged")
    omega: SignalSeries | None = Field(default=None, description="speed [rad/s], when logged")
    i: SignalSeries | None = Field(default=None, description="current [A], when simulated")
    residual: ResidualSeries = Field(description="the equation error")

    def signals(self) -> dict[str, SignalSeries]:
        """The present signals by name, in the order theta, omega, i."""
        return {name: s for name, s in (("theta", self.theta), ("omega", self.omega), ("i", self.i))
                if s is not None}


class IdentResult(OmitNone):
    """The result of :func:`mpcsmc_cli.ident.fit.identify` (``identify --json``; with ``series`` the sidecar)."""

    omit_when_none: ClassVar[tuple[str, ...]] = ("series",)

    parameters: dict[str, Estimate] = Field(description="free parameter -> its estimate")
    fixed: dict[str, float] = Field(description="the parameters held fixed and their values")
    correlation: Correlation = Field(description="the estimates' correlation")
    residual_std: dict[str, float] = Field(description="equation -> residual std of the inverse model")
    fit: Fits = Field(description="fit % per signal")
    residual_tests: EquationResidualTests = Field(description="the tests of the first equation's residual")
    data: IdentData = Field(description="the log")
    method: Method = Field(description="how the estimates were obtained")
    idim_ls: dict[str, Estimate] = Field(description="the IDIM-LS estimates (the start of any refinement)")
    warnings: tuple[str, ...] = Field(description="what the user should know about this identification")
    series: IdentSeries | None = Field(default=None, description="the report's plotted data")

    def to_json(self, series: bool = False) -> dict[str, Any]:
        """The ``--json`` object; with ``series`` the sidecar's (the report's plots)."""
        out = self.model_dump(mode="json", exclude=None if series else {"series"})
        prune_omitted(self, out)
        return out


class SignalFit(Record):
    """A simulated output against the logged one."""

    fit: float | None = Field(description="fit % (None: a constant signal)")
    rmse: float = Field(description="root mean square error")
    max_error: float = Field(description="largest absolute error")


class ValidationResult(Record):
    """The result of :func:`mpcsmc_cli.ident.fit.validate_log` (``validate --json``)."""

    signals: dict[str, SignalFit] = Field(description="signal -> its fit")
    residual_tests: SignalResidualTests = Field(description="the tests of the first output's error")
    scheme: str = Field(description="how the model is simulated from the logged input")
    data: LogInfo = Field(description="the log")
    warnings: tuple[str, ...] = Field(description="what the log's reading noticed")
    min_fit: float | None = Field(default=None, description="the --min-fit gate [%] (None: no gate)")
    passed: bool | None = Field(default=None, description="whether every signal's fit % met it (None: no gate)")

    def below(self, min_fit: float | None) -> list[str]:
        """The signals whose fit % is below ``min_fit`` (or not defined); none without a gate."""
        if min_fit is None:
            return []
        return [s for s, v in self.signals.items() if v.fit is None or v.fit < min_fit]

    def gated(self, min_fit: float | None) -> "ValidationResult":
        """This result with the ``--min-fit`` gate and its verdict."""
        return self.model_copy(update={"min_fit": min_fit,
                                       "passed": None if min_fit is None else not self.below(min_fit)})
