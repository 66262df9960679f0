"""Goal flow, the success metric and the reward of the 6D pose-alignment task.

The success metric is the mean distance between corresponding points of the object and
of the goal over the object's fixed surface sample (occlusion-independent). HACMan measured
the same distance over the currently observed points only, which depends on the view;
both are reported.
"""

from __future__ import annotations

import numpy as np

from nonprehensile_gym.geometry import transform

SUCCESS_DISTANCE = 0.03
"""An episode succeeds when the mean corresponding-point distance is below this, m."""


def goal_flow(points: np.ndarray, object_pose: np.ndarray, goal_pose: np.ndarray) -> np.ndarray:
    """Per-point goal flow T_goal T_obj^-1 p - p.

    Args:
        points: (N, 3) points on the object, world frame, m.
        object_pose, goal_pose: (4, 4) object -> world transforms, now and at the goal.
    Returns:
        (N, 3) displacement that carries each point to its place at the goal, m.
    """
    relative = goal_pose @ np.linalg.inv(object_pose)
    return transform(relative, points) - points


def corresponding_point_distance(surface_points: np.ndarray, object_pose: np.ndarray,
                                 goal_pose: np.ndarray) -> float:  # fmt: skip
    """Mean distance between each object-frame point (N, 3; m, at the episode's scale)
    placed at the object's pose and at the goal pose, m."""
    now = transform(object_pose, surface_points)
    goal = transform(goal_pose, surface_points)
    return float(np.linalg.norm(goal - now, axis=1).mean())


def observed_flow_distance(flow: np.ndarray) -> float:
    """HACMan's metric: mean norm of the goal flow of the observed object points, m."""
    return float(np.linalg.norm(flow, axis=1).mean())


def reward(distance: float) -> float:
    """reward = -distance (m): no bonus, no scaling, as in HACMan."""
    return -float(distance)


def is_success(distance: float, success_distance: float = SUCCESS_DISTANCE) -> bool:
    """Whether the mean corresponding-point distance (m) is below ``success_distance`` (m)."""
    return bool(distance < success_distance)
