"""MuJoCo's warnings reach stderr as one line each, never stdout or a MUJOCO_LOG.TXT in the working directory."""
from __future__ import annotations

import subprocess
import sys

UNSTABLE_STEP = (
    "import cnvae_suite, mujoco\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><joint/><geom size=\"1\"/></body></worldbody></mujoco>')\n"
    "d = mujoco.MjData(m)\n"
    "d.qvel[0] = 1e20\n"
    "mujoco.mj_step(m, d)\n"
    "print('stepped')\n")


def test_an_unstable_step_warns_on_stderr_only(tmp_path):
    done = subprocess.run([sys.executable, "-c", UNSTABLE_STEP], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, check=True)
    assert done.stdout.strip().splitlines()[-1] == "stepped" and "QVEL" not in done.stdout
    assert any(line.startswith("[mujoco] Nan, Inf or huge value in QVEL") for line in done.stderr.splitlines())
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
