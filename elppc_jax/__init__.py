"""elppc-jax: batched, differentiable simulator of the adaptive fault-tolerant prescribed-performance controller
for Euler-Lagrange systems, applied to a 2-link arm (docs/model.md gives the paper and its equations).

One entry point, ``simulate(gains, scenarios, SimConfig(integrator=RK4(dt) | ImplicitKick(dt) | Sampled(...) |
Kvaerno5(...)))``, and its traceable core ``simulate_batch`` for callers that jit or differentiate it themselves."""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("elppc-jax")
except PackageNotFoundError:       # run from a source tree that was never installed
    __version__ = "unknown"

from .closed_loop import Exogenous, LoopState, PlantState, Signals, closed_loop_rates, exogenous, initial_state
from .controllers import CONTROLLER_NAMES, CONTROLLERS, Controller, ControllerLaw, ControllerOutput, ControllerState, \
    LawInputs, controller, log_ppc_law, paper_law, pd_gravity_law, virtual_control
from .envelope import envelope, normalised_error
from .faults import AdditiveFault, FaultSchedule, actual_torque, additive_fault, fault_regime
from .friction import LuGreParams, lugre, steady_state_friction, stribeck
from .gains import TUNABLE_FIELDS, Gains, paper_gains
from .execution import Execution
from .integrators import INTEGRATORS, RK4, AbstractIntegrator, FixedStep, ImplicitKick, Integrator, Kvaerno5, Sampled, \
    rk4_step, rk4_step_inputs
from .lagrangian import lagrangian_plant, planar_arm
from .metrics import METRIC_NAMES, METRIC_UNITS, Metrics
from .plant import TWO_LINK, Plant, PlantParams, acceleration
from .reference import Reference, reference
from .scenario import PAPER_CASES, Scenario, batch_size, paper_case, scenario_at, stack_scenarios
from .sim_config import SimConfig
from .simulate import SimResult, simulate, simulate_batch, stack_gains
from .trajectory import Trajectory
from .validation import validate_inputs

__all__ = [
    "AbstractIntegrator", "AdditiveFault", "CONTROLLERS", "CONTROLLER_NAMES", "Controller", "ControllerLaw",
    "ControllerOutput", "LawInputs",
    "ControllerState", "Execution", "Exogenous", "FaultSchedule", "FixedStep", "Gains", "INTEGRATORS", "ImplicitKick",
    "Integrator", "Kvaerno5",
    "LoopState", "LuGreParams", "METRIC_NAMES", "METRIC_UNITS", "Metrics", "PAPER_CASES", "Plant", "PlantParams",
    "PlantState",
    "RK4", "Reference", "Sampled", "Scenario", "Signals", "SimConfig", "SimResult", "TUNABLE_FIELDS", "TWO_LINK",
    "Trajectory", "acceleration", "actual_torque", "additive_fault", "batch_size", "closed_loop_rates",
    "controller", "envelope", "exogenous", "fault_regime", "initial_state",
    "lagrangian_plant", "log_ppc_law",
    "lugre", "normalised_error", "paper_case", "paper_gains", "paper_law", "pd_gravity_law", "planar_arm",
    "reference", "rk4_step", "rk4_step_inputs", "scenario_at", "simulate", "simulate_batch", "stack_gains",
    "stack_scenarios", "steady_state_friction", "stribeck", "validate_inputs", "virtual_control",
]
