"""Scripted experts for RoboMimic Lift, Can and Square on robosuite 1.5.2.

Action (OSC_POSE delta, input in [-1, 1]): ``[dx, dy, dz, rx, ry, rz, gripper]``; a full-scale
position command moves the hand about 1.2 cm per step and a full-scale rotation turns it about
0.06 rad per step (measured at control_freq 20); rotations act in the world frame; gripper +1
closes. Each expert is a phase machine with a timeout per phase, falls back to re-approaching
when the object slips, and keeps the gripper pointing down with a chosen heading.
"""

from __future__ import annotations

import math

import numpy as np

from pss.scripted.base import Expert
from pss.scripted.geometry import gripper_yaw, quat_to_mat, rotvec, top_down, wrap, yaw_of_quat

OPEN, CLOSE = -1.0, 1.0
ROT_SCALE = 0.06  # rad per step at full-scale rotation command
WRIST = (math.radians(-92), math.radians(82))  # usable gripper headings (joint limits)


class RobosuiteExpert(Expert):
    action_dim = 7
    motion_dims = slice(0, 6)
    step_scale = 0.0118

    def __init__(self, op, rng):
        super().__init__(op, rng)
        self.offset = np.append(rng.normal(0.0, op.grasp_offset, 2), 0.0)
        self.height = op.approach_height * rng.uniform(0.8, 1.2)
        self.grip = OPEN
        self.yaw_target: float | None = None

    def state(self, env):
        s = env.raw_state()
        self.eef = s["robot0_eef_pos"]
        self.R = quat_to_mat(s["robot0_eef_quat"])
        self.width = float(np.abs(s["robot0_gripper_qpos"]).sum())
        return s

    def orient(self, yaw: float | None) -> np.ndarray:
        """Rotation command towards a top-down gripper at heading ``yaw`` (current if None)."""
        if yaw is None:
            yaw = gripper_yaw(self.R)
        err = rotvec(top_down(yaw) @ self.R.T)
        cmd = 0.5 * err / ROT_SCALE
        n = np.linalg.norm(cmd)
        return cmd * (0.8 / n) if n > 0.8 else cmd

    def command(self, target: np.ndarray, speed: float = 1.0) -> np.ndarray:
        a = np.zeros(7)
        a[:3] = self.goto(self.eef, target, speed)
        a[3:6] = self.orient(self.yaw_target)
        a[6] = self.grip
        return a

    def hold(self) -> np.ndarray:
        return self.command(self.eef)

    def timed_out(self, limit: int) -> bool:
        return self.phase_steps > limit


def _grasp_yaw(obj_yaw: float, period: float, current: float) -> float:
    """Gripper heading equivalent to ``obj_yaw`` modulo ``period`` that lies in the wrist range,
    closest to ``current``."""
    best, cost = None, math.inf
    for k in range(-4, 5):
        cand = obj_yaw + k * period
        if WRIST[0] <= cand <= WRIST[1] and abs(cand - current) < cost:
            best, cost = cand, abs(cand - current)
    if best is None:
        best = min(max(wrap(obj_yaw), WRIST[0]), WRIST[1])
    return best


class LiftExpert(RobosuiteExpert):
    """Above the cube, align with its faces, descend, close, lift."""

    pace = 0.45  # MH Lift demonstrations average 104 steps; a full-speed script needs ~35

    def plan(self, env):
        s = self.state(env)
        cube = s["cube_pos"]
        if self.yaw_target is None:
            cube_yaw = yaw_of_quat(s["cube_quat"])
            self.yaw_target = _grasp_yaw(cube_yaw, math.pi / 2, gripper_yaw(self.R))
        grasp = cube + self.offset
        self.noise_scale = 0.35 if self.phase == 1 else 1.0
        if self.phase == 0:  # approach from above
            self.grip = OPEN
            tgt = grasp + [0, 0, self.height]
            if (
                np.linalg.norm((self.eef - tgt)[:2]) < self.tol(0.01)
                and abs(self.eef[2] - tgt[2]) < self.tol(0.02)
                or self.timed_out(80)
            ):
                self.next_phase()
            return self.command(tgt)
        if self.phase == 1:  # descend
            tgt = grasp + [0, 0, -0.003]
            if np.linalg.norm(self.eef - tgt) < self.tol(0.008) or self.timed_out(50):
                self.next_phase()
            return self.command(tgt, speed=0.7)
        if self.phase == 2:  # close
            self.grip = CLOSE
            if self.phase_steps >= 8:
                self.next_phase()
            return self.hold()
        # lift; fall back to a new approach if the cube is not in the hand
        if np.linalg.norm(cube - self.eef) > 0.03 or self.width < 0.01:
            self.grip = OPEN
            self.next_phase(0)
            return self.hold()
        if self.regrasp_left and self.phase_steps == 3:
            self.regrasp_left = 0
            self.grip = OPEN
            self.next_phase(0)
            return self.hold()
        return self.command(grasp + [0, 0, 0.15], speed=0.8)


class CanExpert(RobosuiteExpert):
    """Grasp the can from above, lift over the bin walls, carry into the target bin, release, retreat."""

    CARRY_Z = 1.03

    def __init__(self, op, rng):
        super().__init__(op, rng)
        # Aim inside the success region (the region's centre sits at the edge of reach).
        self.place = np.array([0.16, 0.36]) + rng.normal(0, 0.012, 2)

    def plan(self, env):
        s = self.state(env)
        can = s["Can_pos"]
        self.yaw_target = 0.0
        grasp = can + self.offset + [0, 0, 0.005]
        held = np.linalg.norm(can - self.eef) < 0.05 and self.width > 0.01
        self.noise_scale = 0.35 if self.phase in (1, 5) else 1.0
        if self.phase == 0:  # above the can
            self.grip = OPEN
            tgt = grasp + [0, 0, 0.06 + self.height]
            if self.eef[2] < can[2] + 0.05 and np.linalg.norm((self.eef - tgt)[:2]) > 0.03:
                tgt = np.array([self.eef[0], self.eef[1], tgt[2]])  # rise before moving sideways
            if (
                np.linalg.norm((self.eef - tgt)[:2]) < self.tol(0.01)
                and abs(self.eef[2] - tgt[2]) < self.tol(0.03)
                or self.timed_out(90)
            ):
                self.next_phase()
            return self.command(tgt)
        if self.phase == 1:  # descend around it
            if np.linalg.norm(self.eef - grasp) < self.tol(0.01) or self.timed_out(60):
                self.next_phase()
            return self.command(grasp, speed=0.7)
        if self.phase == 2:  # close
            self.grip = CLOSE
            if self.phase_steps >= 8:
                self.next_phase()
            return self.hold()
        if self.phase in (3, 4, 5) and not held:
            self.grip = OPEN
            self.next_phase(0)
            return self.hold()
        if self.phase == 3:  # lift straight up
            if self.regrasp_left and self.phase_steps == 4:
                self.regrasp_left = 0
                self.grip = OPEN
                self.next_phase(0)
                return self.hold()
            tgt = np.array([self.eef[0], self.eef[1], self.CARRY_Z])
            if self.eef[2] > self.CARRY_Z - self.tol(0.03) or self.timed_out(60):
                self.next_phase()
            return self.command(tgt)
        if self.phase == 4:  # carry over the target bin
            tgt = np.array([*self.place, self.CARRY_Z])
            if np.linalg.norm((self.eef - tgt)[:2]) < self.tol(0.015) or self.timed_out(120):
                self.next_phase()
            return self.command(tgt)
        if self.phase == 5:  # lower into the bin
            tgt = np.array([*self.place, 0.93])
            if self.eef[2] < 0.95 or self.timed_out(60):
                self.next_phase()
            return self.command(tgt, speed=0.7)
        if self.phase == 6:  # release
            self.grip = OPEN
            if self.phase_steps >= 6:
                self.next_phase()
            return self.hold()
        # retreat upwards so the gripper is clear of the can
        return self.command(np.array([self.eef[0], self.eef[1], 1.05]))


class SquareExpert(RobosuiteExpert):
    """Grasp the nut's handle, lift above the peg, turn the nut square to the peg, lower, release."""

    CARRY_Z = 1.0
    HANDLE = 0.054  # handle site, metres from the nut centre along the nut's x axis

    def __init__(self, op, rng):
        super().__init__(op, rng)
        self._prev_nut: np.ndarray | None = None
        self.steady = 0

    def plan(self, env):
        s = self.state(env)
        nut, q = s["SquareNut_pos"], s["SquareNut_quat"]
        nut_yaw = yaw_of_quat(q)
        peg = env.sim.sim.data.body_xpos[env.sim.peg1_body_id]
        handle = nut + self.HANDLE * np.array([math.cos(nut_yaw), math.sin(nut_yaw), 0.0])
        grasp = handle + self.offset + [0, 0, 0.004]
        held = (
            abs(np.linalg.norm((self.eef - nut)[:2]) - self.HANDLE) < 0.025
            and self.width > 0.006
            and self.phase >= 3
        )
        self.noise_scale = 0.35 if self.phase in (1, 4, 5) else 1.0
        if self.phase == 0:  # above the handle, gripper across it
            self.grip = OPEN
            self.yaw_target = _grasp_yaw(nut_yaw, math.pi, gripper_yaw(self.R))
            tgt = grasp + [0, 0, self.height]
            if self.eef[2] < nut[2] + 0.04 and np.linalg.norm((self.eef - tgt)[:2]) > 0.03:
                tgt = np.array([self.eef[0], self.eef[1], tgt[2]])
            yaw_ok = (
                abs(wrap(gripper_yaw(self.R) - self.yaw_target))
                < math.radians(6) * self.op.tolerance
            )
            if (
                np.linalg.norm((self.eef - tgt)[:2]) < self.tol(0.008)
                and abs(self.eef[2] - tgt[2]) < self.tol(0.02)
                and yaw_ok
            ) or self.timed_out(100):
                self.next_phase()
            return self.command(tgt)
        if self.phase == 1:  # descend onto the handle
            if np.linalg.norm(self.eef - grasp) < self.tol(0.007) or self.timed_out(60):
                self.next_phase()
            return self.command(grasp, speed=0.6)
        if self.phase == 2:  # close
            self.grip = CLOSE
            if self.phase_steps >= 8:
                self.next_phase()
                self.yaw_target = self._place_yaw(nut_yaw)
            return self.hold()
        if not held:
            if self.phase >= 6:  # released on purpose: retreat
                return self.command(np.array([self.eef[0], self.eef[1], 1.05]))
            self.grip = OPEN
            self.yaw_target = None
            self.next_phase(0)
            return self.hold()
        # Holding: the target for the hand moves the nut centre over the peg.
        over_peg = self.eef[:2] + (peg[:2] - nut[:2])
        if self.phase == 3:  # lift above the peg top
            if self.regrasp_left and self.phase_steps == 4:
                self.regrasp_left = 0
                self.grip = OPEN
                self.yaw_target = None
                self.next_phase(0)
                return self.hold()
            if self.eef[2] > self.CARRY_Z - self.tol(0.02) or self.timed_out(60):
                self.next_phase()
            return self.command(np.array([self.eef[0], self.eef[1], self.CARRY_Z]))
        err_xy = float(np.linalg.norm(peg[:2] - nut[:2]))
        moving = (
            float(np.linalg.norm(nut[:2] - self._prev_nut)) if self._prev_nut is not None else 1.0
        )
        self._prev_nut = nut[:2].copy()
        if self.phase == 4:  # carry and turn; lower only once steady and aligned
            err_yaw = abs(wrap(4 * nut_yaw) / 4)  # distance to the nearest multiple of 90 degrees
            aligned = err_xy < self.tol(0.004) and err_yaw < math.radians(3) * self.op.tolerance
            self.steady = self.steady + 1 if aligned and moving < 0.0015 else 0
            if self.steady >= 3 or self.timed_out(150):
                self.next_phase()
            return self.command(np.array([*over_peg, self.CARRY_Z]), speed=0.8)
        if self.phase == 5:  # lower over the peg, still centring
            if nut[2] < 0.86 or self.timed_out(80):
                self.next_phase()
            elif nut[2] > 0.94 and self.phase_steps > 12 and err_xy > 0.005:
                self.next_phase(4)  # caught on the peg top: lift, centre again
                self.steady = 0
                return self.command(np.array([*over_peg, self.CARRY_Z]))
            return self.command(np.array([*over_peg, 0.83]), speed=0.4)
        self.grip = OPEN  # release, then retreat
        if self.phase_steps >= 6:
            return self.command(np.array([self.eef[0], self.eef[1], 1.05]))
        return self.hold()

    def _place_yaw(self, nut_yaw: float) -> float:
        """Gripper heading that turns the nut to a multiple of 90 degrees, the handle not pointing
        away from the robot, within the wrist range."""
        g = gripper_yaw(self.R)
        options = []
        for target in (math.pi / 2, math.pi, -math.pi / 2, 0.0):
            d = wrap(target - nut_yaw)
            cand = g + d
            if WRIST[0] <= cand <= WRIST[1]:
                options.append((abs(d) + (10.0 if target == 0.0 else 0.0), cand))
        return min(options)[1] if options else g
