"""The dynamics core: numpy (and numba, optional, for one-state kernels), nothing from ROS.

    from ledyn_ros.dynamics import OneState, inverse_dynamics, load_model, split_torques
    model = load_model("puma560").with_payload(1.0)
    parts = split_torques(model, q, qd, qdd)      # .inertial .coriolis .gravity .total
    total = inverse_dynamics(model, q, qd, qdd)   # the total alone, cheaper
    arm = OneState(model)                         # one state from floats (the node's call)
"""
from .errors import LedynError, ModelError, PayloadError, StateError
from .lagrange_euler import (LETerms, P_i, P_ij, P_ijk, coriolis_tensor, delta_matrices, gravity_vector,
                             inertia_matrix, le_split, link_transforms)
from .loader import available_models, load_model, model_from_dict
from .metric import coriolis_error_list, coriolis_error_pct
from .model import PAYLOAD_MODELS, Joint, Link, Payload, RobotModel, pseudo_inertia
from .one_state import OneState, Parts
from .split import TorqueSplit, inverse_dynamics, split_torques

__all__ = [
    "LedynError", "ModelError", "PayloadError", "StateError",
    "LETerms", "P_i", "P_ij", "P_ijk", "coriolis_tensor", "delta_matrices", "gravity_vector",
    "inertia_matrix", "le_split", "link_transforms",
    "available_models", "load_model", "model_from_dict",
    "coriolis_error_list", "coriolis_error_pct",
    "PAYLOAD_MODELS", "Joint", "Link", "Payload", "RobotModel", "pseudo_inertia",
    "OneState", "Parts", "TorqueSplit", "inverse_dynamics", "split_torques",
]
