"""elppc-jax: batched, differentiable simulator of the adaptive fault-tolerant prescribed-performance controller
for Euler-Lagrange systems (the paper in shared/paper), applied to a 2-link arm."""

from .closed_loop import Exogenous, LoopState, PlantState, Signals, closed_loop_rates, closed_loop_rates_at, exogenous, \
    initial_state
from .controller import ControllerLaw, ControllerOutput, ControllerState, paper_controller, paper_controller_law, \
    virtual_control
from .controllers import CONTROLLER_NAMES, CONTROLLERS, controller_law
from .envelope import envelope, normalised_error
from .faults import AdditiveFault, FaultSchedule, actual_torque, additive_fault, fault_regime
from .friction import LuGreParams, lugre, steady_state_friction, stribeck
from .gains import TUNABLE_FIELDS, Gains, paper_gains
from .integrate import Trajectory, integrate_fixed_step
from .lagrangian import lagrangian_plant, planar_arm
from .log_ppc import log_ppc_law
from .metrics import METRIC_NAMES, Metrics
from .pd_gravity import pd_gravity_law
from .plant import TWO_LINK, Plant, PlantParams, acceleration
from .reference import Reference, reference
from .rk4 import rk4_step, rk4_step_inputs
from .scenario import PAPER_CASES, Scenario, batch_size, paper_case, scenario_at, stack_scenarios
from .sim_config import DEFAULT_DT, SimConfig
from .simulate import SimResult, batch_program, simulate, simulate_batch, simulate_batch_accurate, simulate_gains, stack_gains
from .validation import validate_inputs

__all__ = [
    "CONTROLLERS", "CONTROLLER_NAMES", "ControllerLaw", "controller_law", "log_ppc_law", "pd_gravity_law",
    "AdditiveFault", "Exogenous", "closed_loop_rates_at", "exogenous", "paper_controller_law", "rk4_step_inputs", "ControllerOutput", "ControllerState", "DEFAULT_DT", "FaultSchedule", "Gains", "LoopState",
    "LuGreParams", "METRIC_NAMES", "Metrics", "PAPER_CASES", "Plant", "PlantParams", "PlantState", "Reference",
    "Scenario", "Signals", "SimConfig", "SimResult", "TUNABLE_FIELDS", "TWO_LINK", "Trajectory", "acceleration",
    "actual_torque", "additive_fault", "batch_size", "closed_loop_rates", "envelope", "fault_regime",
    "initial_state", "integrate_fixed_step", "lagrangian_plant", "lugre", "normalised_error", "paper_case",
    "paper_controller", "paper_gains", "planar_arm", "reference", "rk4_step", "scenario_at", "simulate",
    "batch_program", "simulate_batch", "simulate_batch_accurate", "simulate_gains", "stack_gains", "stack_scenarios", "steady_state_friction", "stribeck", "validate_inputs", "virtual_control",
]
