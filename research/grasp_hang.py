"""How an object hangs in the 4-DoF oracle's grasp: its tilt and centre offset, and where its centre of mass is.

Usage: python research/grasp_hang.py --object NAME [--objects-file SPEC.toml ...] [--yaws 0,40,-60,80,-85]
           [--gripper Robotiq140Gripper] [--out FILE.json]
e.g.   python research/grasp_hang.py --object power_drill

For each start yaw the 4-DoF oracle (the true pose error) positions the gripper over the object's
origin, the task's pre-grasp point, then runs the scripted grasp (lower, close, lift, hold, shake). It
prints the outcome, how far the object tilted in the hand and the strict rule's centre offset (the
object's axis at the grasp height against the approach axis; the rule allows 25 mm). An object held far
from its centre of mass swings about the pads' axis and uses up that margin even in the oracle's hand:
the centre of mass (MuJoCo's body_ipos, in the object's frame) shows where the origin
(``origin_xy_m`` of its spec) would hold it level. Use it to check a user object's pre-grasp point.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_json_atomic


def parse_yaws(text: str) -> list[float]:
    """'0,40,-60' -> [0.0, 40.0, -60.0]; one-line exit on anything else."""
    try:
        yaws = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        sys.exit(f"grasp_hang.py: --yaws {text!r} must be comma-separated degrees in [-90, 90), e.g. 0,40,-60")
    if not yaws or any(not -90.0 <= yaw < 90.0 for yaw in yaws):
        sys.exit(f"grasp_hang.py: --yaws {text!r} must be comma-separated degrees in [-90, 90), e.g. 0,40,-60")
    return yaws


def hang(object_name: str, objects_file: list[str], yaws: list[float], gripper: str) -> dict:
    """The oracle's grasp of `object_name` at each start yaw: outcome, tilt (deg) and centre offset (mm)."""
    from cnvae_suite.envs.factory import default_env_meta, make_env
    from cnvae_suite.policies.oracle import Oracle4DoFPolicy

    env = make_env(default_env_meta("PreGrasp4DoF"), object=object_name, objects_file=objects_file or None,
                   gripper_types=gripper, use_camera_obs=False, has_offscreen_renderer=False, ignore_done=True, seed=0)
    try:
        oracle = Oracle4DoFPolicy(env.controller.action_scale)
        body = env.object_body_id
        record = {"object": object_name, "gripper": gripper, "mass_kg": round(float(env.sim.model.body_mass[body]), 4),
                  "centre_of_mass_in_object_frame_mm": [round(1000 * float(v), 1) for v in env.sim.model.body_ipos[body]],
                  "centre_tolerance_mm": 1000 * env.grasp_centre_tolerance_m, "grasps": []}
        for yaw in yaws:
            obs = env.reset(start_offset_xy_m=(0.05, -0.03), start_yaw_deg=yaw, start_height_m=0.0)
            for _ in range(30):
                obs, _, _, _ = env.step(oracle(obs))
                if oracle.done(obs):
                    break
            outcome = env.grasp()
            up = np.array(env.sim.data.body_xmat[body]).reshape(3, 3)[2, 2]
            record["grasps"].append({"start_yaw_deg": yaw, "success": bool(outcome["grasp_success"]),
                                     "tilt_deg": round(float(np.degrees(np.arccos(np.clip(up, -1.0, 1.0)))), 1),
                                     "centre_offset_mm": round(1000 * float(outcome["grasp_centre_offset_m"]), 1)})
        return record
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--object", required=True, help="a catalog object, or one of --objects-file")
    parser.add_argument("--objects-file", action="append", default=[], help="extra object spec TOML (repeatable)")
    parser.add_argument("--yaws", default="0,40,-60,80,-85", help="start yaws of the object, degrees (default 0,40,-60,80,-85)")
    parser.add_argument("--gripper", default="Robotiq140Gripper", choices=("Robotiq140Gripper", "Robotiq85Gripper"))
    parser.add_argument("--out", type=Path, default=None, help="also write the record as JSON here")
    args = parser.parse_args()
    yaws = parse_yaws(args.yaws)
    try:
        record = hang(args.object, args.objects_file, yaws, args.gripper)
    except CnvaeError as error:
        sys.exit(f"grasp_hang.py: {error}")
    print(f"{record['object']} ({record['mass_kg']} kg) with the {record['gripper']}: centre of mass "
          f"{record['centre_of_mass_in_object_frame_mm']} mm in the object's frame (its origin is the pre-grasp point)")
    for grasp in record["grasps"]:
        print(f"  start yaw {grasp['start_yaw_deg']:6.1f} deg: {'held' if grasp['success'] else 'FAILED'}, tilted "
              f"{grasp['tilt_deg']:.1f} deg, centre offset {grasp['centre_offset_mm']:.1f} mm "
              f"(allowed {record['centre_tolerance_mm']:.0f})")
    if args.out is not None:
        write_json_atomic(args.out, record)


if __name__ == "__main__":
    main()
