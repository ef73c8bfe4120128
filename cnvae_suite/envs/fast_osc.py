"""robosuite's OSC_POSE torque law for one 6-dof arm, evaluated directly on MuJoCo's arrays.

robosuite runs its controllers at every physics substep through Python wrappers: a name lookup per
Jacobian, a fresh (3, nv) array per call, ``mj_fullM`` into a new matrix, three pseudo-inverses,
origin updates that world-frame goals never read, and per-step history buffers. A cProfile of
PreGraspPositioning steps put robosuite's robot control at most of a step's cost (the figures:
docs/history.md; shared/docs/findings.md "Speed"). :class:`ArmOSC` computes the same torques to
round-off in a fraction of robosuite's time a substep; :class:`RobotControl` writes the gripper
command, constant within a control step, once per control step.

The law (robosuite ``controllers/parts/arm/osc.py`` with absolute world-frame goals, fixed
impedance, position and orientation uncoupled, no interpolator), with J the grip-site Jacobian on
the arm's dofs, M the arm block of the mass matrix and A = J M^-1 J^T::

    F   = kp * [p* - p; e_R(R*, R)] - kd * J qdot        (e_R: robosuite's orientation_error)
    tau = J^T [A_pp^-1 F_p; A_rr^-1 F_r] + qfrc_bias

robosuite inverts with ``pinv``; here the same symmetric positive-definite systems are solved by
Cholesky. robosuite also adds a nullspace posture torque N^T M (10 (q0 - q) - 2 sqrt(10) qdot) with
N = I - Jbar J, which is zero for a square J (round-off on the UR5e).
"""
from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np


def _vee_of_difference() -> np.ndarray:
    """The (3, 9) matrix E with E vec(P) = vee(P - P^T) = (P12 - P21, P20 - P02, P01 - P10)."""
    E = np.zeros((3, 9))
    for row, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        E[row, 3 * i + j], E[row, 3 * j + i] = 1.0, -1.0
    return E


_VEE_OF_DIFFERENCE = _vee_of_difference()


def _span(indexes: Sequence[int]) -> slice | None:
    """``indexes`` as a slice when they are consecutive (then array[slice] is a view), else None."""
    idx = np.asarray(indexes, dtype=int)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return None


def unsupported_reason(osc, actuator_ids: Sequence[int] = ()) -> str | None:
    """Why :class:`ArmOSC` cannot stand in for this robosuite part controller (None: it can)."""
    checks = {
        "not an OSC part controller": not hasattr(osc, "uncoupling") or not hasattr(osc, "goal_ori"),
        "input_type is not 'absolute'": getattr(osc, "input_type", None) != "absolute",
        "input_ref_frame is not 'world'": getattr(osc, "input_ref_frame", None) != "world",
        "impedance_mode is not 'fixed'": getattr(osc, "impedance_mode", None) != "fixed",
        "orientation is not controlled": not getattr(osc, "use_ori", False),
        "position and orientation are coupled": not getattr(osc, "uncoupling", False),
        "an interpolator is set": getattr(osc, "interpolator_pos", None) is not None
        or getattr(osc, "interpolator_ori", None) is not None,
        "lite_physics is off": not getattr(osc, "lite_physics", False),
        "more than one reference site": getattr(osc, "num_ref_sites", 1) != 1,
        "the arm does not have 6 dofs": len(getattr(osc, "qvel_index", ())) != 6,
        "the arm's dofs or actuators are not consecutive": _span(getattr(osc, "qvel_index", ())) is None
        or _span(getattr(osc, "qpos_index", ())) is None or _span(actuator_ids) is None,
    }
    return next((reason for reason, failed in checks.items() if failed), None)


class ArmOSC:
    """OSC_POSE torques for one 6-dof arm from MuJoCo's arrays, written into ``data.ctrl``.

    Build it from robosuite's part controller (gains, joints, site) and the arm's actuators; call
    :meth:`set_goal` once per control step and :meth:`apply` once per physics substep, after
    ``mj_step1`` (which fills site poses, ``qM`` and ``qfrc_bias``) and before ``mj_step2``.

    The linear algebra runs through MuJoCo's ``mju_*`` routines on preallocated arrays and views of
    MjData: a call costs a fraction of one ``np.linalg.solve``, whose Python overhead dominates on
    6x6 systems. A 6-dof arm has a square Jacobian, so robosuite's nullspace term (I - Jbar J = 0)
    is round-off and is left out.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, osc, actuator_ids: Sequence[int]) -> None:
        reason = unsupported_reason(osc, actuator_ids)
        if reason is not None:
            raise ValueError(f"ArmOSC cannot replace this controller: {reason}")
        self.model, self.data = model, data
        self.site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, osc.ref_name)
        dofs, actuators = _span(osc.qvel_index), _span(actuator_ids)
        self.dofs = dofs
        # Views into MjData (valid for its lifetime; a hard reset makes a new MjData and a new ArmOSC).
        self._qvel, self._qM = data.qvel, data.qM
        self._site_pos, self._site_mat = data.site_xpos[self.site_id], data.site_xmat[self.site_id].reshape(3, 3)
        self._bias = data.qfrc_bias[dofs]
        self._ctrl = data.ctrl[actuators]
        self.ctrl_low = np.array(model.actuator_ctrlrange[actuators, 0])
        self.ctrl_high = np.array(model.actuator_ctrlrange[actuators, 1])
        self.kp = np.array(osc.kp, dtype=float)
        self.kd = np.array(osc.kd, dtype=float)
        self.kp_half = self.kp * np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])
        self._jac = np.zeros((6, model.nv))
        self._jacp, self._jacr = self._jac[:3], self._jac[3:]
        self._full_m = np.zeros((model.nv, model.nv))
        self._chol_m = np.zeros((6, 6))
        self._J = np.zeros((6, 6))
        self._J_minv = np.zeros((6, 6))  # J M^-1 (row i: M^-1 J_i, M symmetric)
        self._rows = [(self._J_minv[row], self._J[row]) for row in range(6)]  # views, made once
        self._blocks = np.zeros((6, 6))  # blockdiag(A_pp, A_rr), A = J M^-1 J^T
        self._error = np.zeros(6)
        self._P = np.zeros((3, 3))
        self._velocity = np.zeros(6)
        self._wrench = np.zeros(6)
        self._decoupled = np.zeros(6)
        self._tau = np.zeros(6)
        self.goal_pos = np.zeros(3)
        self.goal_ori = np.eye(3)

    def set_goal(self, goal_pos: np.ndarray, goal_ori: np.ndarray) -> None:
        """World-frame goal (m, 3x3 rotation), until the next call."""
        self.goal_pos[:] = goal_pos
        self.goal_ori[:] = np.reshape(goal_ori, (3, 3))

    def torques(self) -> np.ndarray:
        """Joint torques (N m) for the current state, before actuator clipping (a reused array)."""
        J, chol_m, blocks, tau = self._J, self._chol_m, self._blocks, self._tau
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site_id)
        J[:] = self._jac[:, self.dofs]
        mujoco.mj_fullM(self.model, self._full_m, self._qM)
        chol_m[:] = self._full_m[self.dofs, self.dofs]
        mujoco.mju_cholFactor(chol_m, 0.0)
        for J_minv_row, J_row in self._rows:
            mujoco.mju_cholSolve(J_minv_row, chol_m, J_row)
        mujoco.mju_mulMatMatT(blocks, self._J_minv, J)
        blocks[:3, 3:] = 0.0
        blocks[3:, :3] = 0.0
        mujoco.mju_cholFactor(blocks, 0.0)
        mujoco.mju_cholSolve(self._decoupled, blocks, self._desired_wrench())
        mujoco.mju_mulMatTVec(tau, J, self._decoupled)
        tau += self._bias
        return tau

    def _desired_wrench(self) -> np.ndarray:
        """kp * [position error; orientation error] - kd * site velocity (robosuite's desired force/torque)."""
        error, P, velocity, wrench = self._error, self._P, self._velocity, self._wrench
        np.subtract(self.goal_pos, self._site_pos, out=error[:3])
        # robosuite's orientation_error, 0.5 * sum_i r_i x r*_i over the columns of R and R*, is
        # 0.5 * vee(P - P^T) with P = R R*^T; the 0.5 sits in kp_half (scaling by 0.5 is exact).
        mujoco.mju_mulMatMatT(P, self._site_mat, self.goal_ori)
        mujoco.mju_mulMatVec(error[3:], _VEE_OF_DIFFERENCE, P.ravel())
        mujoco.mju_mulMatVec(velocity, self._jac, self._qvel)  # robosuite's get_site_xvel{p,r}
        np.multiply(self.kd, velocity, out=velocity)
        np.multiply(self.kp_half, error, out=wrench)
        wrench -= velocity
        return wrench

    def apply(self) -> None:
        """Write the torques, clipped to the actuators' control range, into ``data.ctrl``."""
        tau = self.torques()
        np.maximum(tau, self.ctrl_low, out=tau)
        np.minimum(tau, self.ctrl_high, out=self._ctrl)


def robot_unsupported_reason(robot) -> str | None:
    """Why :class:`RobotControl` cannot stand in for ``robot.control`` (None: it can)."""
    composite = robot.composite_controller
    if getattr(robot, "is_mobile", False):
        return "a mobile base (robosuite subtracts the base's velocity; ArmOSC assumes it is zero)"
    if len(composite.arms) != 1:
        return "not a single-arm robot"
    arm = composite.arms[0]
    parts = set(composite.part_controllers)
    if not parts <= {arm, robot.get_gripper_name(arm)} or arm not in parts:
        return f"unexpected part controllers {sorted(parts)}"
    if not all(robot._enabled_parts.get(part, False) for part in parts):
        return "a part controller is disabled"
    return unsupported_reason(composite.part_controllers[arm], robot._ref_actuators_indexes_dict[arm])


class RobotControl:
    """``robot.control`` for one arm and its gripper, minus what the targets of PLANAR_XY never use.

    Per physics substep it only writes the arm's OSC torques (:class:`ArmOSC`). Per control step
    (:meth:`take_goals`, after the composite controller's ``set_goal``) it copies the OSC goal and
    writes the gripper command: robosuite's gripper controller outputs the same value at every
    substep of a control step, so one write is the same control signal. Skipped, as nothing in
    cnvae-suite reads them: the composite's origin updates (only base-frame goals use them) and the
    robot's history buffers (``recent_qpos``, ``recent_ee_*``: robosuite's Wipe task reads them).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, robot) -> None:
        reason = robot_unsupported_reason(robot)
        if reason is not None:
            raise ValueError(f"RobotControl cannot replace robot.control: {reason}")
        composite = robot.composite_controller
        arm = composite.arms[0]
        self.composite = composite
        if hasattr(composite, "refresh_part_state"):  # PLANAR_XY: nothing reads the part state now
            composite.refresh_part_state = False
        self.osc = composite.part_controllers[arm]
        self.arm = ArmOSC(model, data, self.osc, robot._ref_actuators_indexes_dict[arm])
        gripper_name = robot.get_gripper_name(arm)
        self.gripper = composite.part_controllers.get(gripper_name)
        self.data = data
        if self.gripper is not None:
            self.gripper_actuators = np.asarray(robot._ref_actuators_indexes_dict[gripper_name], dtype=int)
            self.gripper_low = np.array(model.actuator_ctrlrange[self.gripper_actuators, 0])
            self.gripper_high = np.array(model.actuator_ctrlrange[self.gripper_actuators, 1])

    def drives(self, model: mujoco.MjModel, data: mujoco.MjData, robot) -> bool:
        """Whether this instance still matches the env's model, data and (per reset rebuilt) controllers."""
        return self.arm.model is model and self.data is data and self.composite is robot.composite_controller \
            and self.osc is self.composite.part_controllers.get(self.composite.arms[0])

    def take_goals(self) -> None:
        """After the composite controller's set_goal: latch the arm goal, write the gripper command."""
        osc = self.osc
        self.arm.set_goal(osc.goal_pos, osc.goal_ori)
        if self.gripper is not None:
            command = np.clip(self.gripper.run_controller(), self.gripper_low, self.gripper_high)
            self.data.ctrl[self.gripper_actuators] = command

    def apply(self) -> None:
        """One physics substep: the arm's OSC torques into ``data.ctrl``."""
        self.arm.apply()
