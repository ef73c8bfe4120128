"""The pre-grasp tasks; importing this module registers them with robosuite."""
from cnvae_suite.envs.pregrasp_grasping import PreGraspGrasping
from cnvae_suite.envs.pregrasp_positioning import PreGraspPositioning

__all__ = ["PreGraspPositioning", "PreGraspGrasping"]
