"""An EGL render followed by every torch optimizer the project uses, in one process, does not crash.

With torch's CUDA build, an optimizer's first step imports torch._dynamo and so triton; loaded after
Mesa's llvmpipe (the EGL renderer), triton's own LLVM bound to Mesa's and the process died with a
segmentation fault (runtime.load_triton_before_rendering). The check runs in a fresh process, as a
user's script would: a crash there fails the test instead of taking pytest down.
"""
from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

from conftest import needs_ycb

import cnvae_suite

SCRIPT = """
import robosuite, torch
import cnvae_suite
env = robosuite.make("PreGraspPositioning", object="tomato_soup_can")
obs = env.reset()
assert obs["robot0_eye_in_hand_image"].std() > 0  # a real frame was rendered
for make in (torch.optim.Adam, torch.optim.LBFGS):
    weight = torch.zeros(3, requires_grad=True)
    optimizer = make([weight])
    def closure():
        optimizer.zero_grad()
        loss = (weight - 1).pow(2).sum()
        loss.backward()
        return loss
    optimizer.step(closure)
    print("stepped", make.__name__, flush=True)
env.close()
"""


def optimizers_in_the_package() -> set[str]:
    """The torch.optim classes the package's code constructs."""
    found = set()
    for path in Path(cnvae_suite.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute) and node.value.attr == "optim":
                found.add(node.attr)
    return found


def test_the_script_covers_every_optimizer_the_package_uses():
    assert optimizers_in_the_package() <= {"Adam", "LBFGS"}, optimizers_in_the_package()


@needs_ycb
def test_an_egl_render_then_every_optimizer_runs_in_one_process():
    done = subprocess.run([sys.executable, "-c", SCRIPT], env={**os.environ, "MUJOCO_GL": "egl"}, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, f"exit {done.returncode}: {done.stderr[-2000:]}"
    assert done.stdout.split() == ["stepped", "Adam", "stepped", "LBFGS"]
