"""The project's own MJCF of Baxter's right arm, written from baxter_description's numbers.

Every kinematic and inertial number below is taken from ``baxter.urdf`` (baxter_description,
BSD licence); no URDF or mesh file is shipped. Geometry is primitive: the URDF's collision
cylinders, plus a few boxes. This module is pure Python (no MuJoCo import): it holds the
numbers (used by the firmware's own gravity model too) and writes MJCF text.

Frames: the world frame is Baxter's ``base``/``torso`` frame (``torso_t0`` is the identity),
x forward, y left, z up, metres. Each link frame is the URDF child frame of its joint; every
right-arm revolute joint turns about its link frame's z axis.

Decisions written down here:

* Helper links with 0.1 g masses (``right_arm_mount``, ``right_upper_elbow_visual``,
  ``right_upper_forearm_visual``, ``right_arm_itb``, camera/range/accelerometer frames,
  ``right_gripper_base``, ``right_gripper``) are kept as welded bodies with their URDF
  masses. They are harmless (no degrees of freedom, 1e-4 kg) and keep our dynamics
  identical to the URDF's, which the fidelity test checks to 1e-6.
* The ``payload`` body is always present, welded at the ``right_gripper`` frame (the URDF
  end point), modelled as a solid sphere of radius :data:`PAYLOAD_RADIUS` about that
  point. With ``payload_kg == 0`` it has no mass and no inertia, so it changes nothing;
  :meth:`services.sim.physics.BaxterSim.set_payload` changes its mass at run time.
* The table (:data:`TABLE_POS`, :data:`TABLE_HALF_SIZE`) stands in front of the robot with
  its top at z = :data:`TABLE_TOP_Z` (torso frame), spanning x 0.5–1.1 m and y −0.9–0.1 m.
  The gripper reaches the top pointing straight down for x ≲ 0.8 m (y −0.1 … −0.3) and
  x ≲ 0.7 m (y down to −0.5), measured with a damped least-squares IK on this model; the
  pick object starts at (0.65, −0.35) on the top. A floor plane sits at :data:`FLOOR_Z` (Baxter's torso frame is
  about 0.9 m above the floor on its pedestal; approximate, only there to catch objects).
* Contacts: arm geoms never collide with each other (contype 2 / conaffinity 1); the
  table and floor (contype 1 / conaffinity 2) collide with the arm; the pick object
  (contype 1 / conaffinity 3) collides with the arm, the table and the floor.
* Series-elastic actuators (``actuator="sea"``): each joint gets a rotor body, a child of
  the joint's parent link at the joint frame, with hinge ``motor_<j>`` on the same axis.
  Its inertia is the joint's ``armature`` (the motor's reflected inertia); the rotor body
  itself is given a negligible mass (:data:`ROTOR_BODY_MASS`, MuJoCo refuses massless
  moving bodies) on the joint axis. A fixed tendon ``spring_<j>`` of length
  θ − q with stiffness k_s and damping b_s is the torsion spring: it puts
  τ_s = k_s (θ − q) + b_s (θ̇ − q̇) on the link and −τ_s on the rotor.
  Actuator ``act_<j>`` is a motor on ``motor_<j>``.
* Rigid ideal actuators (``actuator="rigid"``): ``act_<j>`` is a motor on the link joint, an
  ideal torque source through a stiff transmission. The motor's reflected inertia is still
  there (the same ``SeaParams.motor_inertia`` as the SEA rotor), as joint ``armature``, unless
  ``rigid_armature=False``. Without it the URDF's light wrist and forearm links
  (down to 5e-4 kg·m² about w2, 0.02 kg·m² about e0 with the other joints free) cannot
  carry a 1 kHz digital position loop with gains near the factory ones: its
  explicitly sampled damping term goes unstable at the 500 Hz Nyquist frequency.
* Actuator control ranges are unlimited: the emulated firmware clips efforts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from of2 import vocab
from of2.recording import Scene
from of2.robot import DAMPING, JOINTS, POSITION_LOWER, POSITION_UPPER

from .actuator import SeaParams

ACTUATORS = vocab.ACTUATOR.values

TIMESTEP = 0.001  # s
GRAVITY = (0.0, 0.0, -9.81)  # m/s², world frame
# Integrator: implicitfast treats joint and tendon damping implicitly, which the 0.7 N·m·s/rad
# URDF damping on the light wrist links (5.7e-4 kg·m² about w2: damping rate 1200 1/s) needs
# at 1 ms. Measured on this model with the firmware in the loop: Euler (also implicit in
# joint damping) gives the same traces, RK4 agrees to 3e-4 rad in transients at ~4× the
# cost (mj_step 40–54 µs against 11–17 µs), implicit costs ~1.5×; none went unstable.
INTEGRATOR = "implicitfast"

# Dry joint friction (frictionloss) is a soft constraint; MuJoCo's default time constant
# (0.02 s) lets a loaded joint creep at ~1 cm/s, which would wake the Stribeck term and
# defeat stiction. 2 ms (two timesteps, the stiffest MuJoCo recommends) holds it.
FRICTION_SOLREF = (0.002, 1.0)
PAYLOAD_RADIUS = 0.03  # m, payload modelled as a solid sphere about the right_gripper frame
ROTOR_BODY_MASS = 1e-9  # kg; rotor inertia lives in the joint armature
ROTOR_BODY_INERTIA = 1e-12  # kg·m²

TABLE_TOP_Z = -0.20  # m, torso frame
TABLE_HALF_SIZE = (0.30, 0.50, 0.02)  # m (x, y, z half extents of the top slab)
TABLE_POS = (0.80, -0.40, TABLE_TOP_Z - TABLE_HALF_SIZE[2])  # m, centre of the top slab
FLOOR_Z = -0.93  # m, approximate floor height under Baxter's pedestal
PICK_OBJECT_MASS = 0.2  # kg
PICK_OBJECT_HALF_SIZE = 0.025  # m, a 5 cm cube
PICK_OBJECT_POS = (0.65, -0.35, TABLE_TOP_Z + PICK_OBJECT_HALF_SIZE)  # m, resting on the table


@dataclass(frozen=True)
class Inertial:
    """URDF ``<inertial>`` of one link.

    Attributes:
        mass: kg.
        com: centre of mass in the link frame (m); every URDF inertial frame used here has rpy 0.
        inertia: (ixx, iyy, izz, ixy, ixz, iyz) about the COM, link-frame axes (kg·m²),
            the order of MJCF ``fullinertia``.
    """

    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class Cylinder:
    """URDF collision cylinder: axis along the link z, centre ``center`` in the link frame (m)."""

    radius: float
    length: float
    center: tuple[float, float, float]


@dataclass(frozen=True)
class Link:
    """One right-arm link and the URDF joint that carries it.

    Attributes:
        name: URDF link name (also the MJCF body name).
        parent: parent link name (``torso`` for the arm mount).
        xyz: joint origin, position of this link frame in the parent frame (m).
        rpy: joint origin roll/pitch/yaw (rad), URDF convention R = Rz(yaw)·Ry(pitch)·Rx(roll).
        joint: revolute joint name turning about this frame's z axis, or None for a fixed joint.
        inertial: mass properties.
        cylinder: URDF collision cylinder, or None.
    """

    name: str
    parent: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    joint: str | None
    inertial: Inertial
    cylinder: Cylinder | None = None


_HELPER = (1e-8, 1e-8, 1e-8, 0.0, 0.0, 0.0)  # inertia of the URDF's 0.1 g helper links
_HPI = 1.57079632679  # the URDF writes π/2 with these digits

# Topological order (a parent always comes before its children).
ARM_LINKS: tuple[Link, ...] = (
    Link("right_arm_mount", "torso", (0.024645, -0.219645, 0.118588), (0.0, 0.0, -0.7854), None,
         Inertial(0.0001, (0.0, 0.0, 0.0), _HELPER)),
    Link("right_upper_shoulder", "right_arm_mount", (0.055695, 0.0, 0.011038), (0.0, 0.0, 0.0), "right_s0",
         Inertial(5.70044, (0.01783, 0.00086, 0.19127),
                  (0.04709102262, 0.03766976455, 0.03595988478, 0.00012787556, 0.00614870039, 0.00078086899)),
         Cylinder(0.06, 0.2722, (0.0, 0.0, 0.1361))),
    Link("right_lower_shoulder", "right_upper_shoulder", (0.069, 0.0, 0.27035), (-_HPI, 0.0, 0.0), "right_s1",
         Inertial(3.22698, (0.06845, 0.00269, -0.00529),
                  (0.01175209419, 0.0278859752, 0.02078749298, -0.00030096398, 0.00207675762, -0.00018821993)),
         Cylinder(0.06, 0.12, (0.0, 0.0, 0.0))),
    Link("right_upper_elbow_visual", "right_lower_shoulder", (0.107, 0.0, 0.0), (_HPI, 0.0, _HPI), None,
         Inertial(0.0001, (0.0, 0.0, 0.0), _HELPER),
         Cylinder(0.06, 0.273, (0.0, 0.0, 0.1365))),
    Link("right_upper_elbow", "right_lower_shoulder", (0.102, 0.0, 0.0), (_HPI, 0.0, _HPI), "right_e0",
         Inertial(4.31272, (-0.00276, 0.00132, 0.18086),
                  (0.02661733557, 0.02844355207, 0.01248008322, 0.00029270634, 0.00392189887, 0.0010838933)),
         Cylinder(0.06, 0.107, (0.0, 0.0, -0.0535))),
    Link("right_lower_elbow", "right_upper_elbow", (0.069, 0.0, 0.26242), (-_HPI, -_HPI, 0.0), "right_e1",
         Inertial(2.07206, (0.02611, 0.00159, -0.01117),
                  (0.00711582686, 0.01318227876, 0.00926852064, 0.00036036173, 0.0007459496, -0.00019663418)),
         Cylinder(0.06, 0.10, (0.0, 0.0, 0.0))),
    Link("right_upper_forearm_visual", "right_lower_elbow", (0.088, 0.0, 0.0), (_HPI, 0.0, _HPI), None,
         Inertial(0.0001, (0.0, 0.0, 0.0), _HELPER),
         Cylinder(0.06, 0.272, (0.0, 0.0, 0.136))),
    Link("right_upper_forearm", "right_lower_elbow", (0.10359, 0.0, 0.0), (_HPI, 0.0, _HPI), "right_w0",
         Inertial(2.24665, (-0.00168, 0.0046, 0.13952),
                  (0.01667742825, 0.01675457264, 0.0037463115, 0.00018403705, 0.00018657629, -0.00064732352)),
         Cylinder(0.06, 0.088, (0.0, 0.0, -0.044))),
    Link("right_arm_itb", "right_upper_forearm", (-0.0565, 0.0, 0.12), (-_HPI, 0.0, _HPI), None,
         Inertial(0.0001, (0.0, 0.0, 0.0), _HELPER)),
    Link("right_lower_forearm", "right_upper_forearm", (0.01, 0.0, 0.2707), (-_HPI, -_HPI, 0.0), "right_w1",
         Inertial(1.60979, (0.06041, 0.00697, 0.006),
                  (0.00387607152, 0.00700537914, 0.0055275524, -0.00044384784, -0.00021115038, 0.00015348067)),
         Cylinder(0.06, 0.10, (0.0, 0.0, 0.0))),
    Link("right_wrist", "right_lower_forearm", (0.115975, 0.0, 0.0), (_HPI, 0.0, _HPI), "right_w2",
         Inertial(0.35093, (0.00198, 0.00125, 0.01855),
                  (0.00025289155, 0.0002688601, 0.0003074118, 0.00000575311, -0.00000159345, -0.00000519818)),
         Cylinder(0.06, 0.165, (0.0, 0.0, 0.0))),
    Link("right_hand", "right_wrist", (0.0, 0.0, 0.11355), (0.0, 0.0, 0.0), None,
         Inertial(0.19125, (0.01093, 0.00042, -0.01532),
                  (0.00017588, 0.00021166377, 0.00023745397, 0.00000147073, 0.0000243633, 0.00000172689)),
         Cylinder(0.04, 0.0464, (0.0, 0.0, -0.0232))),
    Link("right_hand_camera", "right_hand", (0.03825, 0.012, 0.015355), (0.0, 0.0, -1.57079633), None,
         Inertial(0.0001, (0.0, 0.0, 0.0), _HELPER)),
    Link("right_hand_camera_axis", "right_hand", (0.03825, 0.012, 0.015355), (0.0, 0.0, 0.0), None,
         Inertial(0.0001, (0.0, 0.0, 0.0), _HELPER)),
    Link("right_hand_range", "right_hand", (0.032, -0.020245, 0.0288), (0.0, -_HPI, -_HPI), None,
         Inertial(0.0001, (0.0, 0.0, 0.0), _HELPER)),
    Link("right_hand_accelerometer", "right_hand", (0.00198, 0.000133, -0.0146), (0.0, 0.0, 0.0), None,
         Inertial(0.0001, (0.0, 0.0, 0.0), _HELPER)),
    Link("right_gripper_base", "right_hand", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None,
         Inertial(0.0001, (0.0, 0.0, 0.0), _HELPER)),
    Link("right_gripper", "right_gripper_base", (0.0, 0.0, 0.025), (0.0, 0.0, 0.0), None,
         Inertial(0.0001, (0.0, 0.0, 0.0), _HELPER)),
)

LINK_NAMES = tuple(link.name for link in ARM_LINKS)

# Primitive visuals where the URDF has meshes or boxes (link, type, size, pos), all link frame.
_EXTRA_VISUALS = (
    ("right_gripper_base", "box", (0.0125, 0.0375, 0.0175), (0.0, 0.0, -0.02)),  # URDF visual box
    ("right_gripper", "box", (0.005, 0.005, 0.005), (0.0, 0.0, 0.0)),  # URDF visual box
)


def rpy_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """URDF roll/pitch/yaw (rad) to a unit quaternion (w, x, y, z): q = qz(yaw)·qy(pitch)·qx(roll)."""
    cr, sr = math.cos(roll / 2.0), math.sin(roll / 2.0)
    cp, sp = math.cos(pitch / 2.0), math.sin(pitch / 2.0)
    cy, sy = math.cos(yaw / 2.0), math.sin(yaw / 2.0)
    return (
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    )


def _f(values) -> str:
    """Floats as MJCF text, round-trip exact (``repr``)."""
    return " ".join(repr(float(v)) for v in values)


def _short(joint_name: str) -> str:
    """``right_s0`` → ``s0``."""
    return joint_name.removeprefix("right_")


def build_mjcf(actuator: str = "sea", payload_kg: float = 0.0, table: bool = True, pick_object: bool = False,
               sea: SeaParams | None = None, rigid_armature: bool = True, integrator: str = INTEGRATOR,
               timestep: float = TIMESTEP, joint_frictionloss: tuple[float, ...] | None = None,
               joint_damping: tuple[float, ...] | None = None) -> str:
    """MJCF text of Baxter's right arm on a fixed torso.

    Args:
        actuator: ``"sea"`` (motor rotor, torsion spring and motor actuator per joint) or
            ``"rigid"`` (ideal torque actuator on each link joint).
        payload_kg: mass of the ``payload`` body welded at the ``right_gripper`` frame (kg, ≥ 0).
        table: add the static table in front of the robot.
        pick_object: add the free ``pick_object`` box resting on the table (needs ``table``).
        sea: series-elastic parameters; default :class:`SeaParams()`. For ``"rigid"`` only
            ``motor_inertia`` is used, see ``rigid_armature``.
        rigid_armature: for ``"rigid"``, put the motor's reflected inertia
            (``sea.motor_inertia``) on each link joint as ``armature``: the same motor, stiffly
            coupled. False gives the bare URDF link dynamics (used by the fidelity test).
        integrator: MuJoCo integrator name (``implicitfast``, ``RK4``, ``Euler``, ``implicit``).
        timestep: physics timestep (s).
        joint_frictionloss: dry friction of each link joint (N·m, (7,), ≥ 0; MuJoCo
            ``frictionloss``); None = none (services/sim/effects.py EffectParams).
        joint_damping: viscous damping of each link joint (N·m·s/rad, (7,), ≥ 0); None = the
            URDF's (of2.robot.DAMPING).

    Returns:
        The MJCF document as a string. Bodies are named after URDF links; joints
        ``right_<j>`` (links) and, for SEA, ``motor_<j>``; tendons ``spring_<j>``;
        actuators ``act_<j>``; sites ``right_hand``, ``right_gripper``, ``payload``.

    Raises:
        ValueError: on an unknown actuator or integrator, a negative or non-finite payload,
            a non-positive timestep, or ``pick_object`` without ``table``.
    """
    if actuator not in ACTUATORS:
        raise ValueError(f"actuator must be one of {ACTUATORS}, not {actuator!r}")
    if not (math.isfinite(payload_kg) and payload_kg >= 0.0):
        raise ValueError(f"payload_kg must be finite and >= 0, not {payload_kg!r}")
    if integrator not in ("implicitfast", "implicit", "RK4", "Euler"):
        raise ValueError(f"integrator must be implicitfast, implicit, RK4 or Euler, not {integrator!r}")
    if not (math.isfinite(timestep) and timestep > 0.0):
        raise ValueError(f"timestep must be > 0 s, not {timestep!r}")
    if pick_object and not table:
        raise ValueError("pick_object needs the table (table=True)")
    sea = SeaParams() if sea is None else sea
    friction = (0.0,) * len(JOINTS) if joint_frictionloss is None else tuple(float(v) for v in joint_frictionloss)
    if len(friction) != len(JOINTS) or not all(math.isfinite(v) and v >= 0.0 for v in friction):
        raise ValueError(f"joint_frictionloss must be {len(JOINTS)} finite values >= 0, not {joint_frictionloss!r}")
    damping = tuple(float(v) for v in (DAMPING if joint_damping is None else joint_damping))
    if len(damping) != len(JOINTS) or not all(math.isfinite(v) and v >= 0.0 for v in damping):
        raise ValueError(f"joint_damping must be {len(JOINTS)} finite values >= 0, not {joint_damping!r}")

    children: dict[str, list[Link]] = {}
    for link in ARM_LINKS:
        children.setdefault(link.parent, []).append(link)
    joint_index = {name: i for i, name in enumerate(f"right_{j}" for j in JOINTS)}

    out: list[str] = []
    w = out.append
    w('<mujoco model="baxter_right_arm_of2">')
    w('  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>')
    w(f'  <option timestep="{timestep!r}" integrator="{integrator}" gravity="{_f(GRAVITY)}"/>')
    w('  <size memory="4M"/>')
    w('  <visual><global offwidth="1280" offheight="960"/></visual>')
    w("  <default>")
    w('    <geom contype="0" conaffinity="0" group="1" rgba="0.5 0.1 0.1 1"/>')
    w('    <default class="arm"><geom contype="2" conaffinity="1" group="2" rgba="0.55 0.12 0.12 1"/></default>')
    w('    <default class="env"><geom contype="1" conaffinity="2" group="0" rgba="0.6 0.5 0.4 1"/></default>')
    w('    <default class="visual"><geom contype="0" conaffinity="0" group="1"/></default>')
    w("  </default>")
    w("  <worldbody>")
    w('    <light name="top" pos="0.5 0 2.5" dir="0 0 -1" directional="true"/>')
    w(f'    <geom name="floor" class="env" type="plane" pos="0 0 {FLOOR_Z!r}" size="3 3 0.05" rgba="0.8 0.8 0.8 1"/>')
    w('    <body name="torso" pos="0 0 0">')
    w('      <geom name="torso_visual" class="visual" type="box" pos="-0.06 0 0.3" size="0.14 0.16 0.34"'
      ' rgba="0.2 0.2 0.2 1"/>')
    w(f'      <geom name="pedestal_visual" class="visual" type="cylinder" pos="0 0 {FLOOR_Z / 2.0!r}"'
      f' size="0.12 {-FLOOR_Z / 2.0!r}" rgba="0.2 0.2 0.2 1"/>')

    def emit(link: Link, depth: int) -> None:
        ind = "  " * depth
        quat = rpy_to_quat(*link.rpy)
        if link.joint is not None and actuator == "sea":
            j = _short(link.joint)
            i = joint_index[link.joint]
            # Rotor: child of the parent link, at the joint frame, turning about the same axis.
            w(f'{ind}<body name="rotor_{j}" pos="{_f(link.xyz)}" quat="{_f(quat)}">')
            w(f'{ind}  <inertial pos="0 0 0" mass="{ROTOR_BODY_MASS!r}" diaginertia="{_f([ROTOR_BODY_INERTIA] * 3)}"/>')
            w(f'{ind}  <joint name="motor_{j}" type="hinge" axis="0 0 1" limited="false"'
              f' armature="{sea.motor_inertia[i]!r}" damping="{sea.motor_damping[i]!r}"'
              f' frictionloss="{sea.motor_friction[i]!r}"/>')
            w(f"{ind}</body>")
        w(f'{ind}<body name="{link.name}" pos="{_f(link.xyz)}" quat="{_f(quat)}">')
        ine = link.inertial
        w(f'{ind}  <inertial pos="{_f(ine.com)}" mass="{ine.mass!r}" fullinertia="{_f(ine.inertia)}"/>')
        if link.joint is not None:
            i = joint_index[link.joint]
            armature = sea.motor_inertia[i] if (actuator == "rigid" and rigid_armature) else 0.0
            w(f'{ind}  <joint name="{link.joint}" type="hinge" axis="0 0 1"'
              f' range="{float(POSITION_LOWER[i])!r} {float(POSITION_UPPER[i])!r}" damping="{damping[i]!r}"'
              f' frictionloss="{friction[i]!r}" armature="{armature!r}"'
              + (f' solreffriction="{FRICTION_SOLREF[0]!r} {FRICTION_SOLREF[1]!r}"' if friction[i] > 0.0 else "")
              + "/>")
        if link.cylinder is not None:
            c = link.cylinder
            w(f'{ind}  <geom name="{link.name}_geom" class="arm" type="cylinder"'
              f' size="{c.radius!r} {c.length / 2.0!r}" pos="{_f(c.center)}"/>')
        for body, gtype, size, pos in _EXTRA_VISUALS:
            if body == link.name:
                w(f'{ind}  <geom name="{body}_geom" class="arm" type="{gtype}" size="{_f(size)}" pos="{_f(pos)}"/>')
        if link.name == "right_hand":
            w(f'{ind}  <site name="right_hand" pos="0 0 0" size="0.01" rgba="0 0 1 0.5"/>')
        if link.name == "right_gripper":
            w(f'{ind}  <site name="right_gripper" pos="0 0 0" size="0.01" rgba="0 1 0 0.5"/>')
            w(f'{ind}  <body name="payload" pos="0 0 0">')
            if payload_kg > 0.0:
                ip = payload_inertia(payload_kg)
                w(f'{ind}    <inertial pos="0 0 0" mass="{payload_kg!r}" diaginertia="{_f([ip] * 3)}"/>')
            w(f'{ind}    <site name="payload" pos="0 0 0" size="0.005"/>')
            w(f'{ind}    <geom name="payload_visual" class="visual" type="sphere" size="{PAYLOAD_RADIUS!r}"'
              ' rgba="0.9 0.7 0.1 0.4"/>')
            w(f"{ind}  </body>")
        for child in children.get(link.name, []):
            emit(child, depth + 1)
        w(f"{ind}</body>")

    for child in children["torso"]:
        emit(child, 3)
    w("    </body>")

    if table:
        w(f'    <body name="table" pos="{_f(TABLE_POS)}">')
        w(f'      <geom name="table_top" class="env" type="box" size="{_f(TABLE_HALF_SIZE)}"/>')
        leg_h = (TABLE_POS[2] - TABLE_HALF_SIZE[2] - FLOOR_Z) / 2.0
        for n, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            lx, ly = sx * (TABLE_HALF_SIZE[0] - 0.03), sy * (TABLE_HALF_SIZE[1] - 0.03)
            w(f'      <geom name="table_leg{n}" class="visual" type="box" size="0.02 0.02 {leg_h!r}"'
              f' pos="{lx!r} {ly!r} {-TABLE_HALF_SIZE[2] - leg_h!r}" rgba="0.6 0.5 0.4 1"/>')
        w("    </body>")
    if pick_object:
        h = PICK_OBJECT_HALF_SIZE
        ib = PICK_OBJECT_MASS * (2.0 * (2.0 * h) ** 2) / 12.0
        w(f'    <body name="pick_object" pos="{_f(PICK_OBJECT_POS)}">')
        w('      <freejoint name="pick_object"/>')
        w(f'      <inertial pos="0 0 0" mass="{PICK_OBJECT_MASS!r}" diaginertia="{_f([ib] * 3)}"/>')
        w(f'      <geom name="pick_object_geom" type="box" size="{_f([h] * 3)}" contype="1" conaffinity="3"'
          ' group="0" rgba="0.1 0.5 0.9 1" friction="1.0 0.01 0.001"/>')
        w("    </body>")
    w("  </worldbody>")

    if actuator == "sea":
        w("  <tendon>")
        for i, j in enumerate(JOINTS):
            w(f'    <fixed name="spring_{j}" stiffness="{sea.spring_stiffness[i]!r}"'
              f' damping="{sea.spring_damping[i]!r}" springlength="0">')
            w(f'      <joint joint="motor_{j}" coef="1"/>')
            w(f'      <joint joint="right_{j}" coef="-1"/>')
            w("    </fixed>")
        w("  </tendon>")
    if pick_object:
        # Grasp: weld of the object to the gripper, off until BaxterSim.set_grasp(True).
        w("  <equality>")
        w('    <weld name="grasp" body1="right_gripper" body2="pick_object" active="false"/>')
        w("  </equality>")
    w("  <actuator>")
    for j in JOINTS:
        target = f"motor_{j}" if actuator == "sea" else f"right_{j}"
        w(f'    <motor name="act_{j}" joint="{target}" gear="1" ctrllimited="false"/>')
    w("  </actuator>")
    w("</mujoco>")
    return "\n".join(out) + "\n"


def payload_inertia(mass_kg: float) -> float:
    """Principal moment (kg·m²) of the payload: solid sphere of :data:`PAYLOAD_RADIUS`."""
    return 0.4 * mass_kg * PAYLOAD_RADIUS**2


def scene(table: bool = True, pick_object: bool = False) -> Scene:
    """The facts of the scene :func:`build_mjcf` builds with these switches, for the recording
    (of2.recording.TRIAL_SCENE): the table's top height and where the pick object rests (m)."""
    if pick_object and not table:
        raise ValueError("the pick object rests on the table: pick_object needs table")
    return Scene(table_top_z=TABLE_TOP_Z if table else None,
                 object_rest_position=tuple(PICK_OBJECT_POS) if pick_object else None,
                 object_half_size=PICK_OBJECT_HALF_SIZE if pick_object else None, source="metadata")
