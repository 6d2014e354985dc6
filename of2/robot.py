"""Facts of the Rethink Baxter right arm, from baxter_description's URDF.

Joint order everywhere in this project: [s0, s1, e0, e1, w0, w1, w2].
Units: rad, rad/s, N·m, N·m·s/rad.
"""

from __future__ import annotations

import numpy as np

JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
JOINT_NAMES = tuple(f"right_{j}" for j in JOINTS)
N_JOINTS = 7

# <limit lower upper> from the URDF (rad)
POSITION_LOWER = np.array([-1.70167993878, -2.147, -3.05417993878, -0.05, -3.059, -1.57079632679, -3.059])
POSITION_UPPER = np.array([1.70167993878, 1.047, 3.05417993878, 2.618, 3.059, 2.094, 3.059])
# <limit effort> (N·m)
EFFORT_LIMIT = np.array([50.0, 100.0, 50.0, 50.0, 15.0, 15.0, 15.0])
# <limit velocity> (rad/s)
VELOCITY_LIMIT = np.array([1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0])
# <dynamics damping> (N·m·s/rad)
DAMPING = np.full(N_JOINTS, 0.7)

# Our reading of the paper's start pose (DESIGN.md "The experiments"):
# [0, 0, 3.14, 0.872, 0, 0] has six entries and e0 = 3.14 is past e0's limit.
PAPER_Q0 = np.array([0.0, 0.0, 3.05, 0.872, 0.0, 0.0, 0.0])

# OF² gains from the paper (Section III)
PAPER_K2 = 30.0
PAPER_KD = 1.0
PAPER_K1 = np.array([0.9, 1.0, 1.0, 0.5, 0.5, 0.5, 0.2])

# Public stand-in for the factory position-controller gains (baxter_simulator,
# right arm), p / i / d. See services/sim/firmware.py for how they are used.
FACTORY_PID_P = np.array([700.0, 10000.0, 4500.0, 5500.0, 1000.0, 900.0, 1000.0])
FACTORY_PID_I = np.array([0.01, 100.0, 35.0, 60.0, 30.0, 0.1, 0.1])
FACTORY_PID_D = np.array([100.0, 100.0, 1.0, 2.0, 0.01, 0.01, 0.01])

# baxter_interface set_joint_position_speed default
DEFAULT_SPEED_RATIO = 0.3
# Baxter's joint-command timeout (s)
DEFAULT_COMMAND_TIMEOUT = 0.2
# Assumed encoder resolution (rad): 14-bit absolute encoders
ENCODER_RESOLUTION = 2 * np.pi / 2**14
