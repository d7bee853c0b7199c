"""Author a robot description (``sim.lite3``) as a UsdPhysics articulation.

Layout of the stage (Z up, metres, kilograms)::

    /lite3                 Xform, PhysicsArticulationRootAPI
    /lite3/base            Xform, RigidBodyAPI, MassAPI      (+ collider prims below each body)
    /lite3/FL_hip ...      bodies placed at their zero-joint-angle poses
    /lite3/joints/FL_HipX  PhysicsRevoluteJoint + angular DriveAPI, limits in degrees
    /lite3/joints/FL_ankle PhysicsFixedJoint (the foot is its own body, so its contact force can be read)

USD angular quantities are per degree: limits are written in degrees and drive stiffness/damping in
N m/deg and N m s/deg. The revolute joints turn about a negative body axis (-x for HipX, -y for HipY and
Knee); USD axes are only X/Y/Z, so each joint frame is rotated 180 deg about z (X -> -X, Y -> -Y).
"""

from __future__ import annotations

import math
from pathlib import Path

from sim.lite3 import Collider, RobotDescription

_DEG = math.pi / 180.0


def _body_positions(desc: RobotDescription, base_height: float) -> dict[str, tuple[float, float, float]]:
    """World positions of all bodies at zero joint angles (no joint frame is rotated at zero)."""
    pos = {desc.links[0].name: (0.0, 0.0, base_height)}
    for joint in desc.joints:  # parents precede children in the table
        p = pos[joint.parent]
        pos[joint.child] = (p[0] + joint.origin[0], p[1] + joint.origin[1], p[2] + joint.origin[2])
    return pos


def _axis_frame(axis: tuple[float, float, float]) -> tuple[str, bool]:
    """USD joint axis token and whether the frame needs the 180 deg z rotation (negative x or y axis)."""
    ax = [round(a) for a in axis]
    if sorted(abs(a) for a in ax) != [0, 0, 1]:
        raise ValueError(f"joint axis {axis} must be a signed unit x, y or z axis")
    k = [abs(a) for a in ax].index(1)
    token = "XYZ"[k]
    negative = ax[k] < 0
    if negative and token == "Z":
        raise ValueError("negative z joint axes are not used by this robot")
    return token, negative


def _author_collider(stage, path: str, col: Collider) -> None:
    from pxr import Gf, UsdGeom, UsdPhysics

    if col.kind == "box":
        geom = UsdGeom.Cube.Define(stage, path)
        geom.CreateSizeAttr(1.0)
        scale = Gf.Vec3f(*col.size)
    elif col.kind == "sphere":
        geom = UsdGeom.Sphere.Define(stage, path)
        geom.CreateRadiusAttr(col.size[0])
        scale = None
    elif col.kind in ("capsule", "cylinder"):
        geom = (UsdGeom.Capsule if col.kind == "capsule" else UsdGeom.Cylinder).Define(stage, path)
        geom.CreateRadiusAttr(col.size[0])
        geom.CreateHeightAttr(col.size[1])
        geom.CreateAxisAttr(col.axis)
        scale = None
    else:
        raise ValueError(f"unknown collider kind {col.kind!r} at {path}")
    xf = UsdGeom.Xformable(geom)
    xf.AddTranslateOp().Set(Gf.Vec3d(*col.pos))
    if col.pitch:
        xf.AddRotateYOp().Set(col.pitch / _DEG)
    if scale is not None:
        xf.AddScaleOp().Set(scale)
    UsdPhysics.CollisionAPI.Apply(geom.GetPrim())


def author_robot_usd(
    desc: RobotDescription,
    path: str | Path,
    *,
    base_height: float = 0.4,
    kp: float = 30.0,
    kd: float = 1.0,
) -> Path:
    """Write ``desc`` to ``path`` as an ASCII USD layer and return the path.

    Args:
        base_height: z of the base in the authored (zero-angle) pose, metres.
        kp, kd: PD gains in N m/rad and N m s/rad, authored on the drives per degree.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics

    path = Path(path)
    layer = Sdf.Layer.CreateNew(str(path), args={"format": "usda"})
    if layer is None:
        raise OSError(f"cannot create USD layer at {path}")
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    root_path = f"/{desc.name}"
    root = UsdGeom.Xform.Define(stage, root_path)
    stage.SetDefaultPrim(root.GetPrim())
    UsdPhysics.ArticulationRootAPI.Apply(root.GetPrim())

    positions = _body_positions(desc, base_height)
    for link in desc.links:
        body_path = f"{root_path}/{link.name}"
        body = UsdGeom.Xform.Define(stage, body_path)
        body.AddTranslateOp().Set(Gf.Vec3d(*positions[link.name]))
        UsdPhysics.RigidBodyAPI.Apply(body.GetPrim())
        mass = UsdPhysics.MassAPI.Apply(body.GetPrim())
        mass.CreateMassAttr(link.mass)
        mass.CreateCenterOfMassAttr(Gf.Vec3f(*link.com))
        mass.CreateDiagonalInertiaAttr(Gf.Vec3f(*link.inertia))
        mass.CreatePrincipalAxesAttr(Gf.Quatf(1.0, 0.0, 0.0, 0.0))
        for k, col in enumerate(link.colliders):
            _author_collider(stage, f"{body_path}/collider_{k}", col)

    UsdGeom.Scope.Define(stage, f"{root_path}/joints")
    flip = Gf.Quatf(0.0, 0.0, 0.0, 1.0)  # 180 deg about z
    ident = Gf.Quatf(1.0, 0.0, 0.0, 0.0)
    for joint in desc.joints:
        jpath = f"{root_path}/joints/{joint.name}"
        if joint.kind == "fixed":
            j = UsdPhysics.FixedJoint.Define(stage, jpath)
            rot = ident
        elif joint.kind == "revolute":
            j = UsdPhysics.RevoluteJoint.Define(stage, jpath)
            token, negative = _axis_frame(joint.axis)
            rot = flip if negative else ident
            j.CreateAxisAttr(token)
            j.CreateLowerLimitAttr(joint.lower / _DEG)
            j.CreateUpperLimitAttr(joint.upper / _DEG)
            drive = UsdPhysics.DriveAPI.Apply(j.GetPrim(), "angular")
            drive.CreateTypeAttr("force")
            drive.CreateStiffnessAttr(kp * _DEG)
            drive.CreateDampingAttr(kd * _DEG)
            drive.CreateMaxForceAttr(joint.effort)
            prim = j.GetPrim()
            prim.CreateAttribute("newton:armature", Sdf.ValueTypeNames.Float).Set(desc.armature)
            prim.CreateAttribute("newton:velocityLimit", Sdf.ValueTypeNames.Float).Set(joint.velocity / _DEG)
        else:
            raise ValueError(f"joint {joint.name}: unknown kind {joint.kind!r}")
        j.CreateBody0Rel().SetTargets([f"{root_path}/{joint.parent}"])
        j.CreateBody1Rel().SetTargets([f"{root_path}/{joint.child}"])
        j.CreateLocalPos0Attr(Gf.Vec3f(*joint.origin))
        j.CreateLocalRot0Attr(rot)
        j.CreateLocalPos1Attr(Gf.Vec3f(0.0, 0.0, 0.0))
        j.CreateLocalRot1Attr(rot)
    layer.Save()
    return path
