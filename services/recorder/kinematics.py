"""Forward kinematics of the project's MJCF, for the recorder's Foxglove channels.

The recorder knows the arm only through what the contract carries: the joint states,
and the arm's model description (MJCF text) that the trial's ``open`` request brings
(the orchestrator builds it with the sim's own MJCF writer, rigid actuators) and that
the recording keeps as an attachment. This module turns joint angles into frame poses
with MuJoCo's own ``mj_kinematics`` on that MJCF, so the 3D view shows exactly the model
the sim integrates. MuJoCo is imported when an :class:`ArmKinematics` is built, not when
this module is imported.

Frames are MuJoCo bodies (URDF link names, plus ``torso``, ``payload``,
``table``, ``pick_object``), arranged as MuJoCo's body tree under
:data:`services.recorder.foxglove.WORLD_FRAME`. A frame is *moving* when its
body carries a joint driven by the joint states (the seven arm joints), and
*static* otherwise: its pose relative to its parent never changes. The pick
object has a free joint that joint states do not describe: it is drawn at its
resting pose on the table unless the trial publishes ContactState messages,
whose ``object_position`` then places it (see :mod:`services.recorder.viz`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from of2 import robot

from .foxglove import WORLD_FRAME, Primitive


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (w, x, y, z) quaternions, broadcasting over leading axes."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


@dataclass(frozen=True)
class FramePoses:
    """Poses of some frames relative to their parents.

    ``parents``/``children``: frame names (N,); ``position`` (N, 3) m in the parent
    frame; ``quat_wxyz`` (N, 4).
    """

    parents: tuple[str, ...]
    children: tuple[str, ...]
    position: np.ndarray
    quat_wxyz: np.ndarray


class ArmKinematics:
    """MuJoCo model of the arm (rigid actuators: no rotor bodies) and its frame tree.

    Args:
        model_mjcf: the arm's MJCF text (as :func:`services.sim.model.build_mjcf` writes it).

    Raises:
        ValueError: MuJoCo cannot compile the text.
    """

    def __init__(self, model_mjcf: str):
        # here, not at the top: a recorder without a 3D view never loads MuJoCo
        import mujoco

        self._mj = mujoco
        self.model = compile_model(model_mjcf)
        self.data = mujoco.MjData(self.model)
        m = self.model
        mujoco.mj_kinematics(m, self.data)
        names = [m.body(b).name for b in range(m.nbody)]
        self.frames = tuple(names[1:])  # every body but the world
        self.parent_of = {names[b]: (WORLD_FRAME if m.body_parentid[b] == 0 else names[m.body_parentid[b]])
                          for b in range(1, m.nbody)}
        self._qadr = {}
        for j in robot.JOINT_NAMES:
            jid = m.joint(j).id
            self._qadr[j] = int(m.jnt_qposadr[jid])
        driven = {int(m.jnt_bodyid[m.joint(j).id]) for j in robot.JOINT_NAMES}
        self._moving = np.array(sorted(driven), dtype=int)
        self._static = np.array([b for b in range(1, m.nbody) if b not in driven], dtype=int)
        self._parent_ids = np.asarray(m.body_parentid, dtype=int)
        self._names = names
        self._pair_names: dict[tuple[int, ...], tuple[tuple[str, ...], tuple[str, ...]]] = {}
        self.qpos0 = np.array(self.data.qpos)

    # --- poses -------------------------------------------------------------------
    def set_joints(self, names, position) -> None:
        """Set the arm joint angles (rad) by name and run ``mj_kinematics``.

        Raises:
            ValueError: an unknown joint name or a non-finite angle.
        """
        d = self.data
        d.qpos[:] = self.qpos0
        for n, q in zip(names, position):
            adr = self._qadr.get(n)
            if adr is None:
                raise ValueError(f"unknown joint {n!r}")
            q = float(q)
            if not np.isfinite(q):
                raise ValueError(f"joint {n} angle is not finite")
            d.qpos[adr] = q
        self._mj.mj_kinematics(self.model, d)

    def _relative(self, bodies: np.ndarray) -> FramePoses:
        # A per-body loop over MuJoCo's own small-vector routines: for seven bodies it is
        # several times cheaper than numpy's per-call overhead on (7, 3) arrays.
        mj, d = self._mj, self.data
        n = len(bodies)
        rel_p = np.empty((n, 3))
        rel_q = np.empty((n, 4))
        qinv = np.empty(4)
        dp = np.empty(3)
        for i, b in enumerate(bodies):
            p = self._parent_ids[b]
            mj.mju_negQuat(qinv, d.xquat[p])
            mj.mju_sub3(dp, d.xpos[b], d.xpos[p])
            mj.mju_rotVecQuat(rel_p[i], dp, qinv)  # R_parentᵀ (x − x_parent)
            mj.mju_mulQuat(rel_q[i], qinv, d.xquat[b])
            mj.mju_normalize4(rel_q[i])
            if rel_q[i, 0] < 0:  # one hemisphere, so equal rotations compare equal
                rel_q[i] *= -1.0
        key = tuple(int(b) for b in bodies)
        names = self._pair_names.get(key)
        if names is None:
            names = self._pair_names[key] = (tuple(self.parent_of[self._names[b]] for b in bodies),
                                             tuple(self._names[b] for b in bodies))
        return FramePoses(names[0], names[1], rel_p, rel_q)

    def moving_poses(self) -> FramePoses:
        """Moving frames (the seven jointed links) relative to their parents, at the last
        :meth:`set_joints`."""
        return self._relative(self._moving)

    def static_poses(self, exclude: tuple[str, ...] = ()) -> FramePoses:
        """Every other frame relative to its parent (constant), but those in ``exclude``."""
        return self._relative(np.array([b for b in self._static if self._names[b] not in exclude], dtype=int))

    def has_frame(self, name: str) -> bool:
        return name in self.parent_of

    # --- geometry ------------------------------------------------------------------
    def primitives(self) -> list[Primitive]:
        """Every visible geom as a Foxglove primitive attached to its body's frame.

        Boxes → cubes, cylinders and capsules → cylinders (a capsule's caps are dropped),
        spheres → spheres, the floor plane → a 2 mm slab at low opacity.
        """
        mj, m = self._mj, self.model
        out = []
        for g in range(m.ngeom):
            rgba = tuple(float(x) for x in m.geom_rgba[g])
            if rgba[3] <= 0.0:
                continue
            t, s = int(m.geom_type[g]), m.geom_size[g]
            if t == mj.mjtGeom.mjGEOM_BOX:
                kind, size = "cube", (2 * s[0], 2 * s[1], 2 * s[2])
            elif t in (mj.mjtGeom.mjGEOM_CYLINDER, mj.mjtGeom.mjGEOM_CAPSULE):
                kind, size = "cylinder", (2 * s[0], 2 * s[0], 2 * s[1])
            elif t == mj.mjtGeom.mjGEOM_SPHERE:
                kind, size = "sphere", (2 * s[0],) * 3
            elif t == mj.mjtGeom.mjGEOM_PLANE:
                kind, size = "cube", (2 * s[0], 2 * s[1], 0.002)
                rgba = rgba[:3] + (0.25,)
            else:
                continue
            b = int(m.geom_bodyid[g])
            out.append(Primitive(frame=WORLD_FRAME if b == 0 else self._names[b], kind=kind,
                                 size=tuple(float(x) for x in size),
                                 position=tuple(float(x) for x in m.geom_pos[g]),
                                 quat_wxyz=tuple(float(x) for x in m.geom_quat[g]), rgba=rgba,
                                 name=m.geom(g).name))
        return out


@functools.lru_cache(maxsize=8)
def compile_model(model_mjcf: str):
    """The compiled MjModel, shared per MJCF text and process (compiling takes tens of
    ms; a model is only read here, each ArmKinematics has its own MjData)."""
    # here, not at the top: a recorder without a 3D view never loads MuJoCo
    import mujoco

    try:
        return mujoco.MjModel.from_xml_string(model_mjcf)
    except Exception as exc:  # mujoco raises ValueError for XML it cannot compile
        raise ValueError(f"the arm model does not compile: {exc}") from None
