"""Stage 2, envs: the PreGrasp tasks, their scene, the PLANAR_XY controller and the env factory.

Importing this package registers the tasks and PLANAR_XY with robosuite.
"""
from cnvae_suite.envs.gymnasium_env import PreGraspGymEnv, register_gymnasium_ids  # noqa: F401  (registers the gymnasium ids)
from cnvae_suite.envs.pregrasp_grasping import PreGraspGrasping
from cnvae_suite.envs.pregrasp_positioning import PreGraspPositioning

__all__ = ["PreGraspPositioning", "PreGraspGrasping"]
