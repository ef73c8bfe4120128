"""cnvae-suite: Conditional NewtonianVAE pre-grasp positioning benchmark for robosuite.

Importing this package registers the tasks ``PreGraspPositioning``, ``PreGraspGrasping`` and
``PreGrasp4DoF`` and the composite controllers ``PLANAR_XY``, ``POSE_4DOF``, ``CNVAE`` and ``CNVAE_4DOF`` with robosuite,
and runs numpy's BLAS and OpenMP (so torch) on one thread in this process and its children
(runtime.pin_numeric_threads): every number is then the same on any machine, executor and worker count.

The pipeline's stages, each a subpackage that imports only from the stages before it:
objects -> envs -> data -> world_model -> policies -> bench -> cli.
"""
from cnvae_suite.runtime import (
    configure_headless_rendering,
    load_triton_before_rendering,
    pin_numeric_threads,
    route_mujoco_warnings,
)

pin_numeric_threads()  # before numpy or torch start their thread pools: numbers independent of the machine
configure_headless_rendering()
load_triton_before_rendering()  # before the first EGL render: torch's CUDA build segfaulted otherwise
route_mujoco_warnings()  # to stderr, one line each: stdout stays the command's own

from cnvae_suite.envs import PreGraspGrasping, PreGraspPositioning  # noqa: E402  (registers the tasks, PLANAR_XY)
from cnvae_suite.envs.pregrasp_4dof import PreGrasp4DoF  # noqa: E402  (registers PreGrasp4DoF, POSE_4DOF)
from cnvae_suite.policies import cnvae_controller  # noqa: E402,F401  (registers CNVAE, CNVAE_4DOF)

__version__ = "0.1.0"
__all__ = ["PreGraspPositioning", "PreGraspGrasping", "PreGrasp4DoF", "__version__"]
