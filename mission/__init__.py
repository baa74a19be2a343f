"""mission: the paper's airspace, cost map, planners and trajectories, as pure numpy/scipy.

No asyncio, sockets, pymavlink, MQTT, clocks or global random state in here (a test checks).

Public API
----------
Grid                     space-time grid Ω = T × X and its WGS84 geodesy
Zone, Airspace           zones, capacity (1), demand (2)-(3), congestion (4)
CostParams, PlannerParams
CostMap, Mode            the RFTT cost map (5), incremental; baseline modes
Operation, Plan          planner input and output
plan_exact, plan_greedy  (6) and (7); plan_sequence for N operations in order
Scenario, load_scenario  scenario files and the shipped scenarios
VehicleLimits            a vehicle's speed, acceleration, jerk and waypoint radius (SI)
congestion_metrics       cumulative, maximum, overload and per-step curves
"""

from mission.airspace import Airspace, Zone, capacity, congestion, demand
from mission.costmap import CostMap, Mode
from mission.errors import (GridError, InfeasiblePlan, MissionError, PlannerStalled, PlanningError,
                            ScenarioError)
from mission.grid import Grid
from mission.params import CostParams, PlannerParams
from mission.planners import Operation, Plan, PlanFailure, plan_exact, plan_greedy, plan_operation, plan_sequence
from mission.scenario import Scenario, builtin_scenarios, load_scenario
from mission.vehicle import VehicleLimits

__all__ = [
    "Airspace", "CostMap", "CostParams", "Grid", "GridError", "InfeasiblePlan", "MissionError", "Mode",
    "Operation", "Plan", "PlanFailure", "PlannerParams", "PlannerStalled", "PlanningError", "Scenario",
    "ScenarioError", "VehicleLimits", "Zone", "builtin_scenarios", "capacity", "congestion", "demand", "load_scenario",
    "plan_exact", "plan_greedy", "plan_operation", "plan_sequence",
]
