"""What a robot computer runs: the exported KiVi policy (onnxruntime) with its contract, the depth preprocessing
(numpy + OpenCV), the observation and the policy loop's state. No torch, Warp or training code is imported.

See ``docs/DEPLOYMENT.md``.
"""

from robot_runtime.contract import Contract, ContractError, DepthSpec, ObservationTerm, load_contract, parse_contract
from robot_runtime.control import PDController, clip_actions, joint_targets
from robot_runtime.depth import DepthBuffer, depth_to_mm, fill_holes, preprocess_depth_cv
from robot_runtime.observation import RobotState, build_observation, projected_gravity, quat_to_matrix
from robot_runtime.policy import OnnxPolicy, check_graph_io
from robot_runtime.runner import PolicyRunner, StepOutput

__all__ = [
    "Contract",
    "ContractError",
    "DepthBuffer",
    "DepthSpec",
    "ObservationTerm",
    "OnnxPolicy",
    "PDController",
    "PolicyRunner",
    "RobotState",
    "StepOutput",
    "build_observation",
    "check_graph_io",
    "clip_actions",
    "depth_to_mm",
    "fill_holes",
    "joint_targets",
    "load_contract",
    "parse_contract",
    "preprocess_depth_cv",
    "projected_gravity",
    "quat_to_matrix",
]
