"""Scripted experts for Fetch pick-and-place and push (Gymnasium-Robotics).

Action: ``[dx, dy, dz, gripper]``; a full-scale position command moves the mocap target 5 cm;
gripper +1 opens, -1 closes.
"""

from __future__ import annotations

import numpy as np

from pss.scripted.base import Expert

OPEN, CLOSE = 1.0, -1.0


def clear_path(
    grip: np.ndarray, target: np.ndarray, obj: np.ndarray, clearance: float = 0.05
) -> np.ndarray:
    """Waypoint that first rises above the block when a straight line could hit it."""
    far = np.linalg.norm((target - grip)[:2]) > 0.03
    low = grip[2] < obj[2] + clearance
    if far and low:
        return np.array([grip[0], grip[1], max(target[2], obj[2] + clearance + 0.01)])
    return target


class FetchPickPlaceExpert(Expert):
    """Approach above the block, descend, close, carry the block to the goal, hold."""

    action_dim = 4
    motion_dims = slice(0, 3)
    step_scale = 0.05

    def __init__(self, op, rng):
        super().__init__(op, rng)
        self.offset = np.append(rng.normal(0.0, op.grasp_offset, 2), 0.0)
        self.height = op.approach_height * rng.uniform(0.7, 1.3)
        self.grip = OPEN

    def plan(self, env) -> np.ndarray:
        s = env.raw_state()
        grip, obj, goal = s["grip_pos"], s["object_pos"], s["goal"]
        width = float(s["gripper_state"].sum())
        a = np.zeros(4)
        target_grasp = obj + self.offset
        if self.phase == 0:  # approach from above, open
            self.grip = OPEN
            tgt = target_grasp + [0, 0, self.height]
            a[:3] = self.goto(grip, clear_path(grip, tgt, obj))
            if (
                np.linalg.norm((grip - tgt)[:2]) < self.tol(0.01)
                and abs(grip[2] - tgt[2]) < self.tol(0.02)
                or self.phase_steps > 25
            ):
                self.next_phase()
        elif self.phase == 1:  # descend
            tgt = target_grasp + [0, 0, -0.005]
            a[:3] = self.goto(grip, tgt, speed=0.8)
            if np.linalg.norm(grip - tgt) < self.tol(0.008) or self.phase_steps > 15:
                self.next_phase()
        elif self.phase == 2:  # close
            self.grip = CLOSE
            a[:3] = 0.0
            if self.phase_steps >= 3:
                self.next_phase()
        elif self.phase == 3:  # carry the block to the goal
            self.grip = CLOSE
            rel = obj - grip
            if np.linalg.norm(rel) > 0.04 or width < 0.002:  # dropped or missed: retry
                self.grip = OPEN
                self.next_phase(0)
            elif self.regrasp_left and self.phase_steps == 4:
                self.regrasp_left = 0
                self.grip = OPEN
                self.next_phase(0)
            else:
                a[:3] = self.goto(obj, goal)
        a[3] = self.grip
        return a


class FetchPushExpert(Expert):
    """Go behind the block (opposite the goal), lower, push it along the block-to-goal line."""

    action_dim = 4
    motion_dims = slice(0, 3)
    step_scale = 0.05

    def __init__(self, op, rng):
        super().__init__(op, rng)
        self.offset = rng.normal(0.0, op.grasp_offset, 2)
        self.height = op.approach_height * rng.uniform(0.7, 1.3)

    def plan(self, env) -> np.ndarray:
        s = env.raw_state()
        grip, obj, goal = s["grip_pos"], s["object_pos"], s["goal"]
        d = (goal - obj)[:2]
        dist = np.linalg.norm(d)
        u = d / dist if dist > 1e-6 else np.array([1.0, 0.0])
        behind = obj[:2] - 0.06 * u + self.offset
        a = np.zeros(4)
        # FetchPush blocks the fingers, so this command has no effect; like a teleoperator's idle
        # trigger it wanders a little instead of being a constant (a constant column would have
        # zero range in the normalization statistics).
        a[3] = CLOSE + 0.2 * self.rng.random()
        if self.phase == 0:  # above the point behind the block
            tgt = np.array([*behind, obj[2] + max(self.height, 0.05)])
            a[:3] = self.goto(grip, clear_path(grip, tgt, obj))
            if np.linalg.norm(grip - tgt) < self.tol(0.015) or self.phase_steps > 20:
                self.next_phase()
        elif self.phase == 1:  # lower to block height
            tgt = np.array([*behind, obj[2]])
            a[:3] = self.goto(grip, tgt, speed=0.8)
            if abs(grip[2] - obj[2]) < self.tol(0.01) or self.phase_steps > 12:
                self.next_phase()
        else:  # push through the block towards the goal
            lateral = obj[:2] - grip[:2]
            lateral -= u * (lateral @ u)
            if np.linalg.norm(lateral) > 0.03 or (obj[:2] - grip[:2]) @ u < 0:  # lost contact line
                self.next_phase(0)
            else:
                tgt = np.array([*(goal[:2] - 0.02 * u), obj[2]])
                a[:3] = self.goto(grip, tgt + np.append(lateral, 0) * 2, speed=0.6)
        return a
