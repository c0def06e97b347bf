"""Episode outcomes."""

import enum


class Status(enum.IntEnum):
    """How an episode ended. An episode still running at the horizon is a TIMEOUT."""

    REACHED = 0
    COLLIDED = 1
    OUT_OF_BOUNDS = 2
    JOINT_LIMIT = 3
    TIMEOUT = 4
    NUMERICAL = 5
