"""Measurement configuration selection (book chapter 12): observability measures, candidate pools with
feasibility filters, random search, pairwise exchange, DETMAX and simulated annealing.

See the README's "Conventions" section for frames and units, and `calib.select._pool` for the
"planning" keys of cell.json (camera and board placement, self-collision).
"""

from calib.select._anneal import AnnealSettings as AnnealSettings
from calib.select._anneal import anneal as anneal
from calib.select._anneal import chain_index as chain_index
from calib.select._anneal import estimate_initial_temperature as estimate_initial_temperature
from calib.select._anneal import initial_temperature_from_acceptance as initial_temperature_from_acceptance
from calib.select._anneal import metropolis_accept as metropolis_accept
from calib.select._anneal import temperature as temperature
from calib.select._base import InitialTemperature as InitialTemperature
from calib.select._base import draw_proposals as draw_proposals
from calib.select._collision import SelfCollision as SelfCollision
from calib.select._engine import thresholds as thresholds
from calib.select._measures import DET_MEASURES as DET_MEASURES
from calib.select._measures import MEASURES as MEASURES
from calib.select._measures import GramCost as GramCost
from calib.select._measures import IncrementalDesign as IncrementalDesign
from calib.select._measures import Measures as Measures
from calib.select._measures import SelectionError as SelectionError
from calib.select._measures import SwapLogDet as SwapLogDet
from calib.select._measures import check_measure as check_measure
from calib.select._measures import cost_of as cost_of
from calib.select._measures import necessary_condition as necessary_condition
from calib.select._measures import svd_measures as svd_measures
from calib.select._plan import METHODS as METHODS
from calib.select._plan import CellSelection as CellSelection
from calib.select._plan import plan_csv_text as plan_csv_text
from calib.select._plan import select as select
from calib.select._plan import select_for_cell as select_for_cell
from calib.select._plan import selection_to_json as selection_to_json
from calib.select._plan import write_selection_to_cell as write_selection_to_cell
from calib.select._pool import FILTERS as FILTERS
from calib.select._pool import CandidatePool as CandidatePool
from calib.select._pool import Feasibility as Feasibility
from calib.select._pool import FilterStep as FilterStep
from calib.select._pool import PlanningInputs as PlanningInputs
from calib.select._pool import apply_filters as apply_filters
from calib.select._pool import cell_pool as cell_pool
from calib.select._pool import draw_verification as draw_verification
from calib.select._pool import grid_pool as grid_pool
from calib.select._pool import planning_inputs as planning_inputs
from calib.select._pool import random_pool as random_pool
from calib.select._pool import within_limits as within_limits
from calib.select._problem import PlanningProblem as PlanningProblem
from calib.select._problem import planning_problem as planning_problem
from calib.select._problem import reference_configurations as reference_configurations
from calib.select._search import SelectionResult as SelectionResult
from calib.select._search import TracePoint as TracePoint
from calib.select._search import detmax as detmax
from calib.select._search import exhaustive_search as exhaustive_search
from calib.select._search import pairwise_exchange as pairwise_exchange
from calib.select._search import random_search as random_search
from calib.select._search import random_subsets as random_subsets
from calib.select._search import state_space_size as state_space_size
from calib.select._search import subset_costs as subset_costs
from calib.select._visibility import FixedCamera as FixedCamera
from calib.select._visibility import HandCamera as HandCamera
from calib.select._visibility import PinholeCamera as PinholeCamera
from calib.select._visibility import ViewLimits as ViewLimits
from calib.select._visibility import fixed_camera_visibility as fixed_camera_visibility
from calib.select._visibility import hand_camera_visibility as hand_camera_visibility
from calib.select._visibility import visibility as visibility

#: The name the workbench (app/planning.py) looks for.
simulated_annealing = anneal
