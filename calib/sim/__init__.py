"""Simulated cells with known kinematic errors, base, tool and noise: the digital twin for tests and demos."""

from calib.sim._images import MOUNTS as MOUNTS
from calib.sim._images import RenderOptions as RenderOptions
from calib.sim._images import SimulatedImageCell as SimulatedImageCell
from calib.sim._images import simulate_image_cell as simulate_image_cell
from calib.sim._images import write_image_cell as write_image_cell
from calib.sim._noise import NOISE_PRESETS as NOISE_PRESETS
from calib.sim._noise import NoiseModel as NoiseModel
from calib.sim._noise import noise_preset as noise_preset
from calib.sim._simulate import DEFAULT_TOOL_POINTS as DEFAULT_TOOL_POINTS
from calib.sim._simulate import SimulatedCell as SimulatedCell
from calib.sim._simulate import fixed_camera_placement as fixed_camera_placement
from calib.sim._simulate import grid_configurations as grid_configurations
from calib.sim._simulate import perturb_parameters as perturb_parameters
from calib.sim._simulate import random_placement as random_placement
from calib.sim._simulate import random_tool as random_tool
from calib.sim._simulate import simulate as simulate
from calib.sim._simulate import write_simulated_cell as write_simulated_cell
from calib.sim._twin import measure_points_with_truth as measure_points_with_truth
from calib.sim._twin import measure_with_truth as measure_with_truth
