"""Kinematic models: D-H, Hayati, CPC, MCPC and the URDF joint-origin model (book chapter 3).

See the README's "Conventions" section for frames, units and parameter names.
"""

from calib.models._base import FramePlacement as FramePlacement
from calib.models._base import Joint as Joint
from calib.models._base import KinematicModel as KinematicModel
from calib.models._base import Singularity as Singularity
from calib.models._choice import ModelChoice as ModelChoice
from calib.models._choice import choose_model as choose_model
from calib.models._convert import CONVENTIONS as CONVENTIONS
from calib.models._convert import convert as convert
from calib.models._convert import cpc_from_model as cpc_from_model
from calib.models._convert import cpc_senses as cpc_senses
from calib.models._convert import dh_family_from_model as dh_family_from_model
from calib.models._convert import hayati_from_model as hayati_from_model
from calib.models._convert import max_fk_difference as max_fk_difference
from calib.models._convert import mcpc_from_model as mcpc_from_model
from calib.models._convert import z_chain_shapes as z_chain_shapes
from calib.models._cpc import CPCModel as CPCModel
from calib.models._cpc import MCPCModel as MCPCModel
from calib.models._cpc import cpc_from_matrix as cpc_from_matrix
from calib.models._cpc import cpc_shape as cpc_shape
from calib.models._cpc import mcpc_from_matrix as mcpc_from_matrix
from calib.models._dh import DHModel as DHModel
from calib.models._dh import HayatiModel as HayatiModel
from calib.models._dh import six_form_from_matrix as six_form_from_matrix
from calib.models._dh import six_form_matrix as six_form_matrix
from calib.models._program import cpc_rotation as cpc_rotation
from calib.models._rank import greedy_independent as greedy_independent
from calib.models._rank import numerical_rank as numerical_rank
from calib.models._rank import pose_jacobian_fd as pose_jacobian_fd
from calib.models._rank import random_configurations as random_configurations
from calib.models._serialize import model_from_dict as model_from_dict
from calib.models._serialize import model_to_dict as model_to_dict
from calib.models._urdf import URDFModel as URDFModel
from calib.models._urdf import urdf_from_model as urdf_from_model
from calib.models._urdf import urdf_model_from_model as urdf_model_from_model
from calib.models._urdf import urdf_model_from_urdf as urdf_model_from_urdf
