"""``robotmdm robot info``: a readable summary of the robot description."""

from __future__ import annotations

import numpy as np

from robotmdm.robot.description import ACTUATOR_CLASS_LEG, load_robot
from robotmdm.robot.kinematics import forward_kinematics, highest_point, lowest_point, shape_frames


def standing_height(robot) -> float:
    """Height of the highest collision point at q = 0 with the soles on z = 0 [m]."""
    body_pos, body_quat = forward_kinematics(
        robot, robot.default_root_pos, robot.default_root_quat, np.zeros(robot.joint_count)
    )
    sp, sq = shape_frames(robot, body_pos, body_quat)
    return float(highest_point(robot, sp, sq) - lowest_point(robot, sp, sq))


def robot_info_text(mjcf: str | None = None) -> str:
    robot = load_robot(mjcf)
    lines = [
        f"robot {robot.name}: {robot.mjcf_path}",
        f"mass {robot.total_mass:.3f} kg, standing height {standing_height(robot):.3f} m, "
        f"{robot.body_count} bodies, {robot.joint_count} actuated DoFs "
        f"({len(robot.lower_body_dofs)} lower body, {len(robot.upper_body_dofs)} upper body), "
        f"{robot.shape_count} collision shapes, timestep {robot.timestep * 1e3:.1f} ms",
        "",
        f"{'#':>2}  {'joint':<22}{'range [deg]':>18}{'kp [Nm/rad]':>13}{'kd':>6}{'tau [Nm]':>10}"
        f"{'speed [rad/s]':>15}  class",
    ]
    for j, name in enumerate(robot.joint_names):
        lo, hi = np.degrees(robot.joint_range[j])
        cls = "leg" if robot.actuator_class[j] == ACTUATOR_CLASS_LEG else "arm/neck"
        lines.append(
            f"{j:>2}  {name:<22}{lo:>8.1f} .. {hi:>6.1f}{robot.actuator_kp[j]:>13.1f}"
            f"{robot.actuator_kd[j]:>6.2f}{robot.actuator_torque_limit[j]:>10.1f}"
            f"{robot.actuator_max_speed[j]:>15.1f}  {cls}"
        )
    return "\n".join(lines)
