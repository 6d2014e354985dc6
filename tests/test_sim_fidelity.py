"""Our MJCF against MuJoCo's own import of baxter_description's URDF.

The URDF lives in the shared reference folder (``<repo>/../shared/reference/baxter.urdf``
or ``$OF2_SHARED/reference/baxter.urdf``); the comparison is skipped when it is absent.
Its meshes are not available, so visual and collision elements are stripped from a
temporary copy; ``<gravity>`` tags (Gazebo-only), ``<gazebo>`` and ``<transmission>`` are
dropped too. The whole robot is imported; the right-arm joints are picked by name (the
other branches hang off the fixed torso and do not couple into the right arm).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

from of2.robot import JOINTS, POSITION_LOWER, POSITION_UPPER
from services.sim.actuator import SeaParams
from services.sim.firmware import GravityModel
from services.sim.model import LINK_NAMES, build_mjcf

N_CONFIGS = 25


def _shared_dir() -> Path:
    env = os.environ.get("OF2_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared"


def _urdf_path() -> Path:
    return _shared_dir() / "reference" / "baxter.urdf"


@pytest.fixture(scope="module")
def reference() -> mujoco.MjModel:
    path = _urdf_path()
    if not path.is_file():
        reason = f"reference URDF not found at {path} (set OF2_SHARED to the shared folder)"
        print(reason)
        pytest.skip(reason)
    root = ET.parse(path).getroot()
    for link in root.findall("link"):
        for tag in ("visual", "collision", "gravity"):
            for el in link.findall(tag):
                link.remove(el)
    for tag in ("gazebo", "transmission"):
        for el in root.findall(tag):
            root.remove(el)
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(ext, "compiler", discardvisual="true", fusestatic="false")
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def _addr(m: mujoco.MjModel, prefix: str) -> tuple[np.ndarray, np.ndarray]:
    qadr = np.array([m.joint(f"{prefix}{j}").qposadr[0] for j in JOINTS])
    vadr = np.array([m.joint(f"{prefix}{j}").dofadr[0] for j in JOINTS])
    return qadr, vadr


def _configs(seed: int = 7) -> np.ndarray:
    return np.random.default_rng(seed).uniform(POSITION_LOWER, POSITION_UPPER, (N_CONFIGS, 7))


def _gravity_and_mass(m: mujoco.MjModel, q: np.ndarray, prefix: str = "right_",
                      motors: bool = False) -> tuple[np.ndarray, np.ndarray, mujoco.MjData]:
    d = mujoco.MjData(m)
    qadr, vadr = _addr(m, prefix)
    d.qpos[qadr] = q
    if motors:
        d.qpos[_addr(m, "motor_")[0]] = q
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    return d.qfrc_bias[vadr].copy(), full[np.ix_(vadr, vadr)], d


def test_reference_ignores_gazebo_gravity_tags(reference):
    # <gravity>0</gravity> in the URDF is a Gazebo flag: MuJoCo's import must keep world gravity.
    assert np.allclose(reference.opt.gravity, [0.0, 0.0, -9.81])


@pytest.mark.parametrize("k", range(N_CONFIGS))
def test_gravity_and_mass_matrix_match_urdf(reference, k):
    ours = mujoco.MjModel.from_xml_string(build_mjcf("rigid", table=False, rigid_armature=False))
    q = _configs()[k]
    g_ref, m_ref, d_ref = _gravity_and_mass(reference, q)
    g_our, m_our, d_our = _gravity_and_mass(ours, q)
    np.testing.assert_allclose(g_our, g_ref, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(m_our, m_ref, rtol=1e-6, atol=1e-10)
    for name in LINK_NAMES:  # same frames for every link, helper links included
        np.testing.assert_allclose(d_our.body(name).xpos, d_ref.body(name).xpos, atol=1e-12)
        np.testing.assert_allclose(d_our.body(name).xmat, d_ref.body(name).xmat, atol=1e-12)


def test_rigid_armature_adds_exactly_the_motor_inertia(reference):
    sea = SeaParams()
    ours = mujoco.MjModel.from_xml_string(build_mjcf("rigid", table=False, rigid_armature=True, sea=sea))
    for q in _configs(11)[:5]:
        _, m_ref, _ = _gravity_and_mass(reference, q)
        _, m_our, _ = _gravity_and_mass(ours, q)
        np.testing.assert_allclose(m_our - np.diag(sea.motor_inertia), m_ref, rtol=1e-6, atol=1e-10)


def test_sea_link_dynamics_match_urdf(reference):
    # Rotor bodies carry 1e-9 kg on the joint axes and their inertia as armature on the motor joints.
    ours = mujoco.MjModel.from_xml_string(build_mjcf("sea", table=False))
    for q in _configs(3)[:10]:
        g_ref, m_ref, _ = _gravity_and_mass(reference, q)
        g_our, m_our, _ = _gravity_and_mass(ours, q, motors=True)
        np.testing.assert_allclose(g_our, g_ref, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(m_our, m_ref, rtol=1e-6, atol=1e-8)


def test_firmware_gravity_model_matches_urdf(reference):
    model = GravityModel()
    for q in _configs(5):
        g_ref, _, _ = _gravity_and_mass(reference, q)
        np.testing.assert_allclose(model.torque(q), g_ref, rtol=1e-6, atol=1e-9)


def test_joint_limits_and_damping_match_urdf(reference):
    ours = mujoco.MjModel.from_xml_string(build_mjcf("rigid", table=False))
    for j in JOINTS:
        a, b = reference.joint(f"right_{j}"), ours.joint(f"right_{j}")
        np.testing.assert_allclose(b.range, a.range, rtol=0, atol=1e-12)
        assert ours.dof_damping[b.dofadr[0]] == pytest.approx(reference.dof_damping[a.dofadr[0]])
        np.testing.assert_allclose(ours.jnt_axis[b.id], reference.jnt_axis[a.id])
