"""Motions -> USD stages (pxr): the robot as a UsdSkel character, or as a prim hierarchy.

Two rigs (``rig=``), both with up axis Z, metersPerUnit 1, timeCodesPerSecond = framesPerSecond =
fps, time code i = frame i, start 0, end n - 1.

``rig="skel"`` (default; opens as an animated character in usdview / Omniverse):

    /Robot                      SkelRoot, default prim (same custom attributes as below)
    /Robot/Skeleton             Skeleton: one joint per body, tokens "torso", "torso/left_hip_yaw_link",
                                ... (the kinematic tree); restTransforms = the bodies' local frames at
                                q = 0 (robot standing at the keyframe height), bindTransforms = their
                                world frames there; custom robotmdm:hingeNames (the MJCF joint of
                                each skeleton joint, "root" for the torso)
    /Robot/Skeleton/Motion      SkelAnimation, the skeleton's animationSource: time-sampled
                                translations (float3; the root's moves, the others are the fixed
                                body offsets) and rotations (quatf: root orientation, and per body
                                q_local = q_body0 * q_hinge(axis, angle)), scales 1
    /Robot/geom/<shape>         Mesh per collision shape (box; sphere and capsule as low-poly
                                meshes), points in bind pose, rigidly bound to its body's joint
                                (primvars:skel:jointIndices / jointWeights, constant)

``rig="xform"`` (the earlier layout, for tools without UsdSkel):

    /Robot                      Xform, default prim; custom attributes
        robotmdm:jointNames       token[]  (uniform)
        robotmdm:jointPositions   double[] per time code [rad], in joint order
        robotmdm:jointVelocities  double[] per time code [rad/s]
    /Robot/torso                Xform, time-sampled translate (double3) + orient (quatd), world
    /Robot/torso/left_hip_yaw_link ...   one Xform per body, nested as the kinematic tree, its
                                          transform relative to the parent body
    /Robot/.../<body>/geom_<shape>        Sphere / Capsule (axis Z) / Cube (size 2, scaled to the
                                          box half extents), static local transform, displayColor

The layer's customLayerData holds ``robotmdm:texts`` (prompt or captions), ``robotmdm:meta``
(the motion's meta as JSON), ``robotmdm:robot`` and ``robotmdm:fps``. Everything is written in
double precision so that world positions read back match the FK to 1e-5 m or better.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from robotmdm.render.scene import as_states, body_frames
from robotmdm.robot.description import GEOM_BOX, GEOM_CAPSULE, GEOM_SPHERE, RobotDescription, load_robot
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import temp_path
from robotmdm.robot.motion import Motion, MotionStates
from robotmdm.robot.rotations import quat_conj, quat_mul, quat_rotate

USD_EXTENSIONS = (".usda", ".usd", ".usdc")


def body_prim_paths(robot: RobotDescription) -> list[str]:
    """Prim path of every body: /Robot/<root>/<child>/..., following the kinematic tree."""
    paths: list[str] = []
    for b in range(robot.body_count):
        p = int(robot.body_parent[b])
        parent = "/Robot" if p < 0 else paths[p]
        paths.append(f"{parent}/{robot.body_names[b]}")
    return paths


def local_body_frames(
    robot: RobotDescription, body_pos: np.ndarray, body_quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World body frames (n, B, 3/4) -> frames relative to the parent body (the root's: world).

    p_local = R_p^T (x_b - x_p),  q_local = q_p^-1 q_b.
    """
    pos = body_pos.astype(np.float64).copy()
    quat = body_quat.astype(np.float64).copy()
    for b in range(robot.body_count):
        p = int(robot.body_parent[b])
        if p < 0:
            continue
        inv = quat_conj(body_quat[:, p])
        pos[:, b] = quat_rotate(inv, body_pos[:, b] - body_pos[:, p])
        quat[:, b] = quat_mul(inv, body_quat[:, b])
    return pos, quat


RIGS = ("skel", "xform")
"""USD layouts: a UsdSkel character or nested Xforms (module docstring)."""


def skeleton_joint_tokens(robot: RobotDescription) -> list[str]:
    """UsdSkel joint paths, one per body in body order: "torso", "torso/left_hip_yaw_link", ..."""
    return [p[len("/Robot/") :] for p in body_prim_paths(robot)]


def _shape_mesh(t: int, size: np.ndarray) -> tuple[np.ndarray, list[int], list[int]]:
    """A small mesh of a collision shape in its own frame: points (P, 3), face counts, indices."""
    if t == GEOM_BOX:
        c = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64) * size
        quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
        return c, [4] * 6, [i for q in quads for i in q]
    # Sphere (and capsule: the sphere's halves pushed apart by +-h along z), 10 x 6 UV grid.
    r = float(size[0])
    h = float(size[1]) if t == GEOM_CAPSULE else 0.0
    lon, lat = 10, 6
    pts = [[0.0, 0.0, -r - h]]
    for i in range(1, lat):
        th = np.pi * i / lat - np.pi / 2
        z = r * np.sin(th) + (h if th > 0 else -h if th < 0 else 0.0)
        for k in range(lon):
            ph = 2 * np.pi * k / lon
            pts.append([r * np.cos(th) * np.cos(ph), r * np.cos(th) * np.sin(ph), z])
    pts.append([0.0, 0.0, r + h])
    top = len(pts) - 1
    counts, idx = [], []
    for k in range(lon):
        counts.append(3)
        idx += [0, 1 + (k + 1) % lon, 1 + k]
    for i in range(lat - 2):
        for k in range(lon):
            a, b = 1 + i * lon + k, 1 + i * lon + (k + 1) % lon
            counts.append(4)
            idx += [a, b, b + lon, a + lon]
    last = 1 + (lat - 2) * lon
    for k in range(lon):
        counts.append(3)
        idx += [last + k, last + (k + 1) % lon, top]
    return np.array(pts), counts, idx


def _matrix(pos: np.ndarray, quat: np.ndarray):
    """Gf.Matrix4d of a rigid transform (row-vector convention of USD: p' = p R^T + t)."""
    from pxr import Gf

    m = Gf.Matrix4d(1.0)
    m.SetTransform(Gf.Rotation(Gf.Quatd(*quat.tolist())), Gf.Vec3d(*pos.tolist()))
    return m


def export_usd(
    source: Motion | MotionStates,
    path: str | Path,
    robot: RobotDescription | None = None,
    texts: list[str] | None = None,
    meta: dict | None = None,
    rig: str = "skel",
) -> Path:
    """Write ``source`` (a motion, or simulated states) as a USD stage at ``path`` (.usda/.usd/.usdc).

    ``texts`` and ``meta`` default to the motion's own; ``rig``: "skel" (UsdSkel character) or
    "xform" (nested Xforms), see the module docstring; the file is written atomically.
    """
    from pxr import Sdf, Usd, UsdGeom, Vt

    path = Path(path)
    if path.suffix.lower() not in USD_EXTENSIONS:
        raise InputError(f"--out {path}: unknown extension {path.suffix or '(none)'!r}; use .usda or .usd")
    if rig not in RIGS:
        raise InputError(f"--rig: unknown {rig!r}, expected one of {', '.join(RIGS)}")
    robot = robot or load_robot()
    states = as_states(source)
    if isinstance(source, Motion):
        texts = source.texts if texts is None else texts
        meta = source.meta if meta is None else meta
    n, fps = states.n_frames, float(states.fps)
    bpos, bquat = body_frames(robot, states)
    lpos, lquat = local_body_frames(robot, bpos, bquat)

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(float(max(n - 1, 0)))
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.GetRootLayer().customLayerData = {
        "robotmdm:texts": Vt.StringArray([str(t) for t in (texts or [])]),
        "robotmdm:meta": json.dumps(meta or {}, default=str),
        "robotmdm:robot": robot.name,
        "robotmdm:fps": fps,
    }
    if rig == "skel":
        from pxr import UsdSkel

        root = UsdSkel.Root.Define(stage, "/Robot")
    else:
        root = UsdGeom.Xform.Define(stage, "/Robot")
    stage.SetDefaultPrim(root.GetPrim())
    rp = root.GetPrim()
    rp.CreateAttribute(
        "robotmdm:jointNames", Sdf.ValueTypeNames.TokenArray, custom=True, variability=Sdf.VariabilityUniform
    ).Set(Vt.TokenArray(list(robot.joint_names)))
    jpos = rp.CreateAttribute("robotmdm:jointPositions", Sdf.ValueTypeNames.DoubleArray, custom=True)
    jvel = rp.CreateAttribute("robotmdm:jointVelocities", Sdf.ValueTypeNames.DoubleArray, custom=True)
    for i in range(n):
        jpos.Set(Vt.DoubleArray(states.joint_pos[i].astype(np.float64).tolist()), Usd.TimeCode(i))
        jvel.Set(Vt.DoubleArray(states.joint_vel[i].astype(np.float64).tolist()), Usd.TimeCode(i))

    if rig == "skel":
        _write_skeleton(stage, robot, lpos, lquat)
    else:
        _write_xforms(stage, robot, lpos, lquat)
    _save_stage(stage, path)
    return path


def _write_skeleton(stage, robot: RobotDescription, lpos: np.ndarray, lquat: np.ndarray) -> None:
    """Skeleton, SkelAnimation and rigidly bound meshes under /Robot (module docstring)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    from robotmdm.robot.kinematics import forward_kinematics

    n, B = lpos.shape[0], robot.body_count
    tokens = Vt.TokenArray(skeleton_joint_tokens(robot))
    rest_pos, rest_quat = forward_kinematics(
        robot, robot.default_root_pos[None], np.array([[1.0, 0.0, 0.0, 0.0]]), np.zeros((1, robot.joint_count))
    )
    rest_lpos, rest_lquat = local_body_frames(robot, rest_pos, rest_quat)
    skel = UsdSkel.Skeleton.Define(stage, "/Robot/Skeleton")
    skel.CreateJointsAttr(tokens)
    skel.CreateJointNamesAttr(Vt.TokenArray(list(robot.body_names)))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([_matrix(rest_lpos[0, b], rest_lquat[0, b]) for b in range(B)]))
    bind = [_matrix(rest_pos[0, b], rest_quat[0, b]) for b in range(B)]
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray(bind))
    skel.GetPrim().CreateAttribute(
        "robotmdm:hingeNames", Sdf.ValueTypeNames.TokenArray, custom=True, variability=Sdf.VariabilityUniform
    ).Set(Vt.TokenArray(["root", *robot.joint_names]))
    anim = UsdSkel.Animation.Define(stage, "/Robot/Skeleton/Motion")
    anim.CreateJointsAttr(tokens)
    tr, rot = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr()
    anim.CreateScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1.0, 1.0, 1.0)] * B))
    for i in range(n):
        tr.Set(Vt.Vec3fArray([Gf.Vec3f(*lpos[i, b].tolist()) for b in range(B)]), Usd.TimeCode(i))
        rot.Set(Vt.QuatfArray([Gf.Quatf(*lquat[i, b].tolist()) for b in range(B)]), Usd.TimeCode(i))
    binding = UsdSkel.BindingAPI.Apply(skel.GetPrim())
    binding.CreateAnimationSourceRel().SetTargets([anim.GetPath()])

    UsdGeom.Scope.Define(stage, "/Robot/geom")
    for s in range(robot.shape_count):
        b, t = int(robot.shape_body[s]), int(robot.shape_type[s])
        pts, counts, idx = _shape_mesh(t, robot.shape_size[s])
        # Shape frame -> body frame -> world at the bind pose.
        local = robot.shape_pos[s] + quat_rotate(robot.shape_quat[s], pts)
        world = rest_pos[0, b] + quat_rotate(rest_quat[0, b], local)
        mesh = UsdGeom.Mesh.Define(stage, f"/Robot/geom/{robot.shape_names[s]}")
        mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*p.tolist()) for p in world]))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray(counts))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(idx))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        lo, hi = world.min(0), world.max(0)
        mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
        mesh.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*robot.shape_rgba[s, :3].tolist())]))
        mb = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
        mb.CreateSkeletonRel().SetTargets([skel.GetPath()])
        mb.CreateJointIndicesPrimvar(constant=True, elementSize=1).Set(Vt.IntArray([b]))
        mb.CreateJointWeightsPrimvar(constant=True, elementSize=1).Set(Vt.FloatArray([1.0]))
        mb.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))


def _write_xforms(stage, robot: RobotDescription, lpos: np.ndarray, lquat: np.ndarray) -> None:
    """One Xform per body, nested as the kinematic tree, with its collision shapes (module docstring)."""
    from pxr import Gf, Usd, UsdGeom, Vt

    n = lpos.shape[0]
    paths = body_prim_paths(robot)
    for b, bpath in enumerate(paths):
        xf = UsdGeom.Xform.Define(stage, bpath)
        t_op = xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
        r_op = xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
        for i in range(n):
            t_op.Set(Gf.Vec3d(*lpos[i, b].tolist()), Usd.TimeCode(i))
            r_op.Set(Gf.Quatd(*lquat[i, b].tolist()), Usd.TimeCode(i))

    for s in range(robot.shape_count):
        spath = f"{paths[int(robot.shape_body[s])]}/geom_{robot.shape_names[s]}"
        t, size = int(robot.shape_type[s]), robot.shape_size[s]
        if t == GEOM_SPHERE:
            geom = UsdGeom.Sphere.Define(stage, spath)
            geom.CreateRadiusAttr(float(size[0]))
            half = np.full(3, size[0])
        elif t == GEOM_CAPSULE:
            geom = UsdGeom.Capsule.Define(stage, spath)
            geom.CreateAxisAttr(UsdGeom.Tokens.z)
            geom.CreateRadiusAttr(float(size[0]))
            geom.CreateHeightAttr(float(2.0 * size[1]))  # spine length without the end caps
            half = np.array([size[0], size[0], size[0] + size[1]])
        elif t == GEOM_BOX:
            geom = UsdGeom.Cube.Define(stage, spath)
            geom.CreateSizeAttr(2.0)  # unit half extent, scaled below
            half = np.ones(3)
        else:  # pragma: no cover - description.py only admits the three types
            raise ValueError(t)
        geom.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*(-half).tolist()), Gf.Vec3f(*half.tolist())]))
        geom.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*robot.shape_rgba[s, :3].tolist())]))
        geom.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*robot.shape_pos[s].tolist()))
        geom.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(*robot.shape_quat[s].tolist()))
        if t == GEOM_BOX:
            geom.AddScaleOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*size.tolist()))


def _save_stage(stage, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = str(temp_path(path, keep_suffix=True))  # USD picks the format by the suffix
    try:
        if not stage.GetRootLayer().Export(tmp):
            raise OSError(f"{path}: USD export failed")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _open(path: str | Path):
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise InputError(f"{path}: not a readable USD stage")
    return stage


def read_usd_skeleton(path: str | Path, robot: RobotDescription | None = None) -> dict[str, np.ndarray]:
    """Read a ``rig="skel"`` stage back through UsdSkel: ``joint_pos`` (n, J) [rad], the hinge
    angles recovered from the animation's local rotations (q_local = q_body0 q_hinge, angle of
    q_body0^-1 q_local about the hinge axis), ``root_pos`` (n, 3) [m], ``root_quat`` (n, 4) (w, x, y, z),
    and ``body_pos`` (n, B, 3) [m], the joints' world positions from ``UsdSkel.SkeletonQuery``."""
    from pxr import Usd, UsdGeom, UsdSkel

    robot = robot or load_robot()
    stage = _open(path)
    skel = UsdSkel.Skeleton.Get(stage, "/Robot/Skeleton")
    if not skel:
        raise InputError(f"{path}: no /Robot/Skeleton (written with --rig xform?)")
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Robot")), Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(skel)
    anim = query.GetAnimQuery()
    start, end = int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode())
    n, B, J = end - start + 1, robot.body_count, robot.joint_count
    out = {"joint_pos": np.zeros((n, J)), "root_pos": np.zeros((n, 3)), "root_quat": np.zeros((n, 4))}
    out["body_pos"] = np.zeros((n, B, 3))
    for i in range(n):
        tc = Usd.TimeCode(start + i)
        tr, rot, _ = anim.ComputeJointLocalTransformComponents(tc)
        q = np.array([[r.GetReal(), *r.GetImaginary()] for r in rot], dtype=np.float64)  # (B, 4) wxyz
        out["root_pos"][i] = np.array(tr[0], dtype=np.float64)
        out["root_quat"][i] = q[0]
        # Hinge angle: q_hinge = q_body0^-1 q_local = (cos a/2, sin a/2 axis).
        qh = quat_mul(quat_conj(robot.body_quat[1:]), q[1:])
        s = (qh[:, 1:] * robot.joint_axis).sum(-1)
        out["joint_pos"][i] = 2.0 * np.arctan2(s, qh[:, 0])
        world = query.ComputeJointWorldTransforms(UsdGeom.XformCache(tc))
        out["body_pos"][i] = np.array([np.array(m.ExtractTranslation()) for m in world])
    return out


def read_usd_body_positions(path: str | Path, robot: RobotDescription | None = None) -> np.ndarray:
    """World body positions at every time code of a stage written by :func:`export_usd` (either
    rig): shape (n, B, 3) [m], from ``ComputeLocalToWorldTransform`` or the UsdSkel query."""
    from pxr import Usd, UsdGeom

    robot = robot or load_robot()
    stage = _open(path)
    if stage.GetPrimAtPath("/Robot/Skeleton"):
        return read_usd_skeleton(path, robot)["body_pos"]
    start, end = int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode())
    prims = [UsdGeom.Xformable(stage.GetPrimAtPath(p)) for p in body_prim_paths(robot)]
    out = np.zeros((end - start + 1, robot.body_count, 3))
    for i in range(start, end + 1):
        for b, prim in enumerate(prims):
            out[i - start, b] = np.array(prim.ComputeLocalToWorldTransform(Usd.TimeCode(i)).ExtractTranslation())
    return out
