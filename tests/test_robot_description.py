"""The Lite3 description, its USD, and a comparison with the manufacturer's public URDF."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from sim import lite3
from sim.robot_usd import author_robot_usd
from tests.conftest import ROOT

USD = ROOT / "robots" / "lite3.usd"

# Our names -> the URDF's.
LINK_MAP = {"base": "TORSO"}
for _leg in lite3.LEGS:
    for _ours, _theirs in (("hip", "HIP"), ("thigh", "THIGH"), ("shank", "SHANK"), ("foot", "FOOT")):
        LINK_MAP[f"{_leg}_{_ours}"] = f"{_leg}_{_theirs}"
JOINT_MAP = {name: f"{name}_joint" for name in lite3.JOINT_NAMES}
JOINT_MAP.update({f"{leg}_ankle": f"{leg}_Ankle" for leg in lite3.LEGS})


def test_committed_usd_is_the_scripts_output(tmp_path):
    out = author_robot_usd(lite3.lite3_description(), tmp_path / "lite3.usd")
    assert out.read_text() == USD.read_text(), "robots/lite3.usd is stale: run python scripts/build_robot_usd.py"


def test_canonical_joint_order_and_facts():
    desc = lite3.lite3_description()
    assert tuple(j.name for j in desc.revolute_joints) == lite3.JOINT_NAMES
    assert [j.effort for j in desc.revolute_joints] == [24.0, 24.0, 36.0] * 4
    assert [j.velocity for j in desc.revolute_joints] == [26.2, 26.2, 17.3] * 4
    assert desc.default_joint_pos == (0.0, -0.8, 1.6) * 4
    assert desc.link("FL_foot").colliders[0].size == (0.022,)
    assert 0 < desc.armature < 0.1
    with pytest.raises(KeyError, match="no link named"):
        desc.link("tail")


def test_matches_reference_urdf(reference_urdf):
    root = ET.parse(reference_urdf).getroot()
    desc = lite3.lite3_description()
    urdf_links = {link.get("name"): link for link in root.findall("link")}
    total = 0.0
    for link in desc.links:
        theirs = urdf_links[LINK_MAP[link.name]]
        mass = float(theirs.find("inertial/mass").get("value"))
        total += mass
        assert link.mass == pytest.approx(mass, rel=0.01), link.name
    assert desc.total_mass == pytest.approx(total, rel=0.01)
    urdf_joints = {j.get("name"): j for j in root.findall("joint")}
    for joint in desc.joints:
        theirs = urdf_joints[JOINT_MAP[joint.name]]
        origin = np.array([float(v) for v in theirs.find("origin").get("xyz").split()])
        assert np.allclose(joint.origin, origin, atol=1e-3), joint.name
        assert theirs.find("parent").get("link") == LINK_MAP[joint.parent]
        assert theirs.find("child").get("link") == LINK_MAP[joint.child]
        if joint.kind == "revolute":
            lim = theirs.find("limit")
            assert (joint.lower, joint.upper) == (float(lim.get("lower")), float(lim.get("upper"))), joint.name
            assert joint.effort == float(lim.get("effort")) and joint.velocity == float(lim.get("velocity"))
            axis = tuple(float(v) for v in theirs.find("axis").get("xyz").split())
            assert joint.axis == axis, joint.name


def test_newton_imports_the_usd_with_radians_and_limits():
    import newton

    builder = newton.ModelBuilder()
    builder.add_usd(str(USD), floating=True, enable_self_collisions=False)
    bodies = [label.rsplit("/", 1)[-1] for label in builder.body_label]
    assert bodies[0] == "base" and all(f in bodies for f in lite3.FOOT_NAMES)
    assert builder.joint_dof_count == 18 and builder.joint_coord_count == 19
    desc = lite3.lite3_description()
    lower = np.array(builder.joint_limit_lower[6:])
    upper = np.array(builder.joint_limit_upper[6:])
    assert np.allclose(lower, [j.lower for j in desc.revolute_joints], atol=1e-6)
    assert np.allclose(upper, [j.upper for j in desc.revolute_joints], atol=1e-6)
    assert np.allclose(builder.joint_effort_limit[6:], [24, 24, 36] * 4)
    assert np.allclose(builder.joint_velocity_limit[6:], [26.2, 26.2, 17.3] * 4, rtol=1e-5)
    assert np.allclose(builder.joint_armature[6:], desc.armature)
    # Drive gains were authored per degree: back in SI they are the paper's Kp, Kd.
    assert np.allclose(builder.joint_target_ke[6:], 30.0, rtol=1e-5)
    assert np.allclose(builder.joint_target_kd[6:], 1.0, rtol=1e-5)
    assert sum(builder.body_mass) == pytest.approx(desc.total_mass, rel=1e-6)


def test_default_pose_puts_feet_under_hips():
    import newton
    import warp as wp

    builder = newton.ModelBuilder()
    builder.add_usd(str(USD), floating=True, enable_self_collisions=False)
    builder.joint_q[7:19] = list(lite3.lite3_description().default_joint_pos)
    model = builder.finalize(device="cpu")
    state = model.state()
    newton.eval_fk(model, model.joint_q, model.joint_qd, state)
    body_q = state.body_q.numpy()
    names = [label.rsplit("/", 1)[-1] for label in builder.body_label]
    drop = lite3.THIGH_LENGTH * math.cos(0.8) + lite3.SHANK_LENGTH * math.cos(0.8)
    for leg in lite3.LEGS:
        hip = body_q[names.index(f"{leg}_thigh"), :3]
        foot = body_q[names.index(f"{leg}_foot"), :3]
        knee = body_q[names.index(f"{leg}_shank"), :3]
        assert foot[2] == pytest.approx(hip[2] - drop, abs=1e-4)
        assert abs(foot[0] - hip[0]) < 0.02, "foot should stand under the hip"
        assert knee[0] < hip[0], "knees bend backwards on the Lite3 (HipY axis is -y)"
    wp.synchronize()
