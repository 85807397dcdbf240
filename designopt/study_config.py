"""The study sections of a config: calibration (free parameters, targets, traces), design
(variables, objective terms, constraints, starts, scenarios, checks, the reference design),
pareto and sensitivity; the physical sections are the model's (designopt.model), the run's
settings designopt.config."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional

from designopt.design_terms import OBJECTIVE_TERMS, terms_doc
from designopt.schema import param, section_field


@dataclass(frozen=True, kw_only=True)
class FreeParameter:
    path: str = param(doc="config key path of the parameter, e.g. weapon.ballistics.burn_coefficient")
    lower: float = param(doc="lower bound (the parameter's unit)")
    upper: float = param(doc="upper bound (the parameter's unit)")

    def check(self) -> None:
        if self.upper <= self.lower:
            raise ValueError("upper", f"a bound greater than lower = {self.lower}")


@dataclass(frozen=True, kw_only=True)
class TraceFile:
    file: str = param(doc="CSV of a measured trace (format: designopt/problems/traces.py), relative to the config "
                          "file named on the command line, or absolute: a time column, then displacements from rest")
    sigma: dict[str, float] = param(doc="quantity -> standard deviation of its measurement noise (SI: m or rad); a "
                                        "column without one has it estimated from its own residual", default={}, gt=0)
    time_offset_s: float = param(unit="s", doc="added to the file's times to give the model's time from the first "
                                               "ignition", default=0.0)


@dataclass(frozen=True, kw_only=True)
class Calibration:
    parameters: tuple[FreeParameter, ...] = section_field(doc="parameters to fit, with bounds")
    targets: dict[str, float] = param(doc="metric name -> target value (SI), e.g. p_max_Pa: 347.11e+6 (weapon "
                                          "calibration; empty with traces)", default={})
    traces: tuple[TraceFile, ...] = section_field(doc="measured time series of the robot to fit (robot, ground or "
                                                      "weapon parameters) instead of targets", default=())
    weights: dict[str, float] = param(doc="metric name -> weight of its squared relative error", default={}, ge=0)
    max_iter: int = param(doc="IPOPT iteration limit", default=100, ge=1, le=100000)
    tol: float = param(unit="-", doc="IPOPT tolerance (dual infeasibility of the scaled least-squares problem)", default=1e-6, gt=0, le=1)


@dataclass(frozen=True, kw_only=True)
class DesignVariable:
    path: str = param(doc="config key path of the design parameter, e.g. robot.mount.stiffness_N_m")
    lower: float = param(doc="lower bound (the parameter's unit)")
    upper: float = param(doc="upper bound (the parameter's unit)")
    initial: Optional[float] = param(doc="starting value (null: the config's value)", default=None)
    scale: Optional[float] = param(doc="IPOPT sees value / scale (null: the starting value)", default=None, gt=0)

    def check(self) -> None:
        if self.upper <= self.lower:
            raise ValueError("upper", f"a bound greater than lower = {self.lower}")
        if self.initial is not None and not self.lower <= self.initial <= self.upper:
            raise ValueError("initial", f"a value within [{self.lower:g}, {self.upper:g}]")




@dataclass(frozen=True, kw_only=True)
class DesignConstraints:
    recoil_travel_max_m: Optional[float] = param(
        unit="m", doc="largest recoil travel of the gun on its mount from rest, through the run (elastic mount)",
        default=None, gt=0, le=0.2)
    mount_travel_max_m: Optional[float] = param(
        unit="m", doc="largest recoil of an elastic mount from its free position (where its stops are measured from: "
                      "the sag under gravity counts), either way, through the run. The stops (robot.mount.travel_m) "
                      "bound it always: a design never engages them (null: they alone)", default=None, gt=0, le=0.2)
    mount_return_max_m: Optional[float] = param(
        unit="m", doc="an elastic mount back within this of its rest position at each next round's ignition "
                      "(null: no limit)", default=None, gt=0, le=0.2)
    suspension_travel_max_m: Optional[float] = param(
        unit="m", doc="largest travel of every suspension unit from its static compression, through the run",
        default=None, gt=0, le=0.5)
    static_sinkage_max_m: Optional[float] = param(
        unit="m", doc="largest static ground sinkage under any wheel ((load / k_z)^(2/3), eq. 19)", default=None, gt=0, le=0.5)
    natural_frequency_min_Hz: Optional[float] = param(
        unit="Hz", doc="every natural frequency of the robot at rest (bolt held) at least this", default=None, gt=0, le=1000)
    natural_frequency_max_Hz: Optional[float] = param(
        unit="Hz", doc="every natural frequency of the robot at rest (bolt held) at most this", default=None, gt=0, le=1000)

    def check(self) -> None:
        lo, hi = self.natural_frequency_min_Hz, self.natural_frequency_max_Hz
        if lo is not None and hi is not None and hi <= lo:
            raise ValueError("natural_frequency_max_Hz", f"a frequency above natural_frequency_min_Hz = {lo:g} Hz")


@dataclass(frozen=True, kw_only=True)
class MultiStart:
    starts: int = param(doc="IPOPT runs: the configured start plus starts - 1 points of a Latin hypercube over the "
                            "bounds (log-uniform where upper/lower >= 10)", default=1, ge=1, le=1000)
    workers: Optional[int] = param(doc="worker processes for the starts (null: the machine's cores)", default=None,
                                   ge=1, le=256)
    seed: int = param(doc="seed of the Latin hypercube", default=0, ge=0)


@dataclass(frozen=True, kw_only=True)
class CollocationOptions:
    degree: int = param(doc="Radau collocation points per element", default=3, ge=1, le=9)
    shot_element_s: float = param(unit="s", doc="element length around each shot (ignition to the end of the gas "
                                                "after-effect) and at the carrier's impacts", default=2.5e-4, gt=0, le=0.01)
    element_s: float = param(unit="s", doc="element length elsewhere", default=2e-3, gt=0, le=0.1)
    refresh_max: int = param(doc="outer passes: re-simulate the full coupled model at the collocation optimum and "
                                 "re-solve with its weapon forces. Each pass moves a positive variable by at most a factor "
                                 "1 + r (r from 0.25, doubled while the reduced model predicts well): a move of 10x "
                                 "from the start takes about 5 passes", default=12, ge=1, le=50)
    refresh_tol: float = param(unit="-", doc="stop the passes when no design variable moves more than this, "
                                             "relative to its scale", default=1e-3, gt=0, le=1)
    kkt_scaling: Literal["matching", "mc64", "auction", "ruiz", "none"] = param(
        doc="how SPRAL scales each KKT system before factorizing it (IPOPT's spral_scaling; matching is IPOPT's "
            "default). On the one-shot mount-spring problem of the tests (20k variables, 3 passes) none took the "
            "collocation from 91 s (matching, 19 IPOPT iterations) to 66 s (20 iterations) at the same optimum to "
            "1e-4 (measured 2026-12-24; auction and ruiz were no faster than matching). Not measured on the 3-round "
            "burst",
        default="matching")


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One ground / firing case of a robust design: the config with ``set``'s key paths replaced."""
    name: str = param(doc="the scenario's name in reports (letters, digits, _ and -)")
    set: dict[str, object] = param(doc="config key path -> value in this scenario, e.g. ground.k_z_N_m1_5: 4.5e+5 "
                                       "(paths under robot, ground, aim, firing, simulation, weapon; not a design "
                                       "variable's; {}: the config as it is)", default={})

    def check(self) -> None:
        if not self.name or not all(c.isalnum() or c in "_-" for c in self.name):
            raise ValueError("name", "a name of letters, digits, _ and -")


@dataclass(frozen=True, kw_only=True)
class Reference:
    """The design a study is judged against: the config with ``set``'s key paths replaced."""
    name: str = param(doc="the reference's name in reports (letters, digits, _ and -)", default="reference")
    set: dict[str, object] = param(doc="config key path -> the reference design's value, e.g. robot.mount.mode: "
                                       "rigid (paths under robot, ground, weapon; design variables included: the "
                                       "reference has its own values of them). {}: the config's own values",
                                   default={})

    def check(self) -> None:
        if not self.name or not all(c.isalnum() or c in "_-" for c in self.name):
            raise ValueError("name", "a name of letters, digits, _ and -")


#: the sections a reference design may change: the robot, its ground and weapon (not the case it is run in)
REFERENCE_SECTIONS = ("robot", "ground", "weapon")


@dataclass(frozen=True, kw_only=True)
class Design:
    variables: tuple[DesignVariable, ...] = section_field(doc="design variables (config key paths) with bounds")
    weights: dict[str, float] = param(doc="objective weights (relative: the objective is the weights' mean of the terms, "
                                          "each over the reference design's value, design.reference, or the start's): "
                                          + terms_doc(),
                                     default={"pitch": 1.0, "x": 1.0}, ge=0)
    reference: Optional[Reference] = section_field(
        doc="the design every result is compared with and the objective normalized by: each term over the "
            "reference's value as `simulate` measures it, so an objective below 1 is better than the reference in "
            "the weights' mean. The config at its own values (the design variables' values, not their initial) with "
            "reference.set applied, run in the same aim, firing, simulation and target. null: the design's start",
        default=None)
    wheel_load_margin_N: float = param(unit="N", doc="every wheel keeps at least this load through the burst (no lift-off)",
                                       default=20.0, ge=0, le=1e4)
    constraints: DesignConstraints = section_field(doc="further limits on the design", default=DesignConstraints())
    transcription: Literal["shooting", "collocation"] = param(
        doc="shooting: the full coupled model through CVODES/IDAS with exact sensitivities; collocation: direct "
            "collocation of the robot with the weapon's internal motion and gas force taken from the full coupled "
            "simulation (refreshed at each pass)", default="shooting")
    collocation: CollocationOptions = section_field(doc="direct-collocation settings", default=CollocationOptions())
    multistart: MultiStart = section_field(doc="several starts (space-filling), in parallel", default=MultiStart())
    peak_grid_s: Optional[float] = param(
        unit="s", doc="shooting's epigraph of the peak terms (pitch, x, recoil_travel, suspension_travel): one "
                      "constraint per side at every multiple of this interval over the run, each smooth in the design "
                      "(its gap to the true peak is about (pi f dt)^2 / 2 of it at frequency f: 0.1 % at 20 Hz and "
                      "0.5 ms). null: one constraint per side on the largest located extremum, exact but not "
                      "differentiable where the largest extremum changes (from one round's or swing's to another's), "
                      "which stalls IPOPT at an optimum where two peaks are equal", default=None, gt=0, le=0.1)
    max_iter: int = param(doc="IPOPT iteration limit", default=40, ge=1, le=100000)
    mu_init: Optional[float] = param(
        unit="-", doc="IPOPT's initial barrier parameter with the monotone (Fiacco-McCormick) update; null: IPOPT's "
                      "adaptive update, which it takes with the limited-memory Hessian and which ignores mu_init. "
                      "Each epigraph row's barrier term pushes its peak variable up, so on the peak grid (hundreds of "
                      "rows per term) a large mu first raises the objective far above the start's (the rigid "
                      "flagship: from 1 to 13 in 7 iterations)", default=None, gt=0, le=10)
    hessian: Literal["limited-memory", "finite-difference"] = param(
        doc="shooting's Hessian of the Lagrangian: limited-memory (IPOPT's L-BFGS; one simulation and one exact "
            "Jacobian per iteration) or finite-difference (forward differences of the exact Jacobian: n more "
            "Jacobians per iteration for n design variables; for smooth problems: where the active peak or a "
            "contact kink changes within a difference step, the differenced Jacobian jumps and is no Hessian)",
        default="limited-memory")
    tol: float = param(unit="-", doc="IPOPT tolerance (the scaled NLP's optimality error); keep it "
                       "well above the integration's noise (integration.rtol): at rtol 1e-6 a tol of 1e-6 let "
                       "round-off decide a line search near a bound", default=1e-4, gt=0, le=1)
    acceptable_tol: Optional[float] = param(
        unit="-", doc="IPOPT stops at an 'acceptable' point (status Solved_To_Acceptable_Level, reported as such) when "
                      "this tolerance holds for 3 iterations and the objective changes by less than "
                      "acceptable_obj_change_tol (null: 10 tol). Gradients through an adaptive integrator are accurate "
                      "to about its tolerance, which bounds what tol can reach", default=None, gt=0, le=1)
    acceptable_obj_change_tol: float = param(unit="-", doc="relative objective change per iteration below which an "
                                                           "acceptable point is taken", default=1e-5, gt=0, le=1)
    scenarios: tuple[Scenario, ...] = section_field(
        doc="robust design: ground / aim / firing cases (config overrides by key path); every constraint holds in "
            "each, and the objective is `robust` over them (each scenario's objective normalized by the baseline "
            "design's values in that scenario). Empty: the config's own case only", default=())
    checks: tuple[Scenario, ...] = section_field(
        doc="cases the optimum is re-simulated in after the optimization, beside the reference and the start (config "
            "overrides by key path, as scenarios: other elevations, a longer burst): every metric, stop contact and "
            "constraint reported in report.md and summary.json, not optimized over", default=())
    robust: Literal["worst", "mean"] = param(
        doc="with scenarios: minimize the worst scenario's objective (an epigraph variable) or their mean",
        default="worst")

    def check(self) -> None:
        unknown = set(self.weights) - set(OBJECTIVE_TERMS)
        if unknown:
            raise ValueError("weights", f"weights of {', '.join(OBJECTIVE_TERMS)} only (got {sorted(unknown)})")
        if not any(w > 0 for w in self.weights.values()):
            raise ValueError("weights", "at least one positive weight")
        for key in ("scenarios", "checks"):
            names = [sc.name for sc in getattr(self, key)]
            if len(set(names)) != len(names):
                raise ValueError(key, f"{key} with distinct names (got {names})")


@dataclass(frozen=True, kw_only=True)
class Executor:
    kind: Literal["process", "serial", "dask"] = param(
        doc="process: worker processes on this machine; serial: in this process; dask: a Dask distributed cluster "
            "(pip install designopt[dask])", default="process")
    address: Optional[str] = param(doc="dask: the scheduler's address, e.g. tcp://10.0.0.5:8786 (null: a local "
                                       "cluster of `workers` processes)", default=None)
    workers: Optional[int] = param(doc="worker processes (null: the machine's cores; --workers overrides)", default=None,
                                   ge=1, le=1024)


@dataclass(frozen=True, kw_only=True)
class Pareto:
    objectives: tuple[str, ...] = param(doc="two or three objective terms to trade (design.weights' names), e.g. "
                                            "[pitch, x]", default=("pitch", "x"))
    points: int = param(doc="points on the front, the anchors (each objective alone) included (--points overrides)",
                        default=7, ge=2, le=400)
    chains: int = param(doc="warm-start chains along the front, solved in parallel; each point starts from its "
                            "neighbour's optimum. Fixed by the config, not by the workers, so the front does not "
                            "depend on the executor", default=2, ge=1, le=64)
    reference_point: Optional[tuple[float, ...]] = param(
        doc="hypervolume reference point in normalized objectives (each over its baseline value); null: 1.1 times "
            "the worst value of each objective over the anchors", default=None)
    executor: Executor = section_field(doc="where the points are solved", default=Executor())

    def check(self) -> None:
        if not 2 <= len(self.objectives) <= 3:
            raise ValueError("objectives", "two or three objective terms")
        unknown = [o for o in self.objectives if o not in OBJECTIVE_TERMS]
        if unknown:
            raise ValueError("objectives", f"terms among {', '.join(OBJECTIVE_TERMS)} (got {unknown})")
        if len(set(self.objectives)) != len(self.objectives):
            raise ValueError("objectives", "distinct terms")
        if self.reference_point is not None and len(self.reference_point) != len(self.objectives):
            raise ValueError("reference_point", f"{len(self.objectives)} numbers, one per objective")
        if self.points < len(self.objectives):
            raise ValueError("points", f"at least {len(self.objectives)} (the anchors)")


@dataclass(frozen=True, kw_only=True)
class SobolSettings:
    ranges: tuple[FreeParameter, ...] = section_field(doc="the uncertain parameters (path, lower, upper), each "
                                                          "uniform on [lower, upper], independent")
    samples: int = param(doc="base sample size N of the Sobol' sequence (a power of 2); the model runs "
                             "N (D + 2) times for D ranges", default=64, ge=4, le=1 << 20)
    seed: int = param(doc="seed of the scrambled Sobol' sequence and of the bootstrap", default=0, ge=0)
    workers: Optional[int] = param(doc="worker processes for the model runs (null or 1: in this process)",
                                   default=None, ge=1, le=256)
    resamples: int = param(doc="bootstrap resamples for the confidence intervals", default=1000, ge=10, le=100000)
    confidence_level: float = param(unit="-", doc="confidence level of the bootstrap intervals", default=0.95,
                                    gt=0, lt=1)

    def check(self) -> None:
        if self.samples & (self.samples - 1):
            raise ValueError("samples", "a power of 2 (the Sobol' sequence's balance properties need it)")
        paths = [r.path for r in self.ranges]
        if not paths:
            raise ValueError("ranges", "at least one range")
        if len(set(paths)) != len(paths):
            raise ValueError("ranges", "distinct key paths")


@dataclass(frozen=True, kw_only=True)
class Sensitivity:
    parameters: tuple[str, ...] = param(doc="key paths of the model parameters for the local sensitivities "
                                            "(empty: every numeric model parameter the model uses, "
                                            "designopt.problems.sensitivity.model_parameters)", default=())
    scales: dict[str, float] = param(doc="key path -> reference size (the parameter's unit) for a parameter whose "
                                         "value is 0: its normalized sensitivity is dJ/dp * scale / J", default={},
                                     gt=0)
    sobol: Optional[SobolSettings] = section_field(doc="global (variance-based) indices over stated ranges "
                                                       "(pip install designopt[sobol])", default=None)
