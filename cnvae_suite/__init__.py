"""cnvae-suite: Conditional NewtonianVAE pre-grasp positioning benchmark for robosuite.

Importing this package registers the tasks ``PreGraspPositioning`` and ``PreGraspGrasping`` and
the composite controllers ``PLANAR_XY`` and ``CNVAE`` with robosuite.
"""
from cnvae_suite.runtime import configure_headless_rendering

configure_headless_rendering()

from cnvae_suite import cnvae_controller, planar_controller  # noqa: E402,F401  (registers PLANAR_XY and CNVAE)
from cnvae_suite.envs import PreGraspGrasping, PreGraspPositioning  # noqa: E402

__version__ = "0.1.0"
__all__ = ["PreGraspPositioning", "PreGraspGrasping", "__version__"]
