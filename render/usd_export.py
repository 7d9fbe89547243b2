"""Motions -> USD stages (pxr): the robot as a prim hierarchy with time-sampled transforms.

Layout of the stage (up axis Z, metersPerUnit 1, timeCodesPerSecond = framesPerSecond = fps,
time code i = frame i, start 0, end n - 1):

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


def export_usd(
    source: Motion | MotionStates,
    path: str | Path,
    robot: RobotDescription | None = None,
    texts: list[str] | None = None,
    meta: dict | None = None,
) -> Path:
    """Write ``source`` (a motion, or simulated states) as a USD stage at ``path`` (.usda/.usd/.usdc).

    ``texts`` and ``meta`` default to the motion's own; the file is written atomically.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    path = Path(path)
    if path.suffix.lower() not in USD_EXTENSIONS:
        raise InputError(f"--out {path}: unknown extension {path.suffix or '(none)'!r}; use .usda or .usd")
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

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = str(temp_path(path, keep_suffix=True))  # USD picks the format by the suffix
    try:
        if not stage.GetRootLayer().Export(tmp):
            raise OSError(f"{path}: USD export failed")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def read_usd_body_positions(path: str | Path, robot: RobotDescription | None = None) -> np.ndarray:
    """World body positions at every time code of a stage written by :func:`export_usd`:
    shape (n, B, 3) [m], from ``ComputeLocalToWorldTransform``."""
    from pxr import Usd, UsdGeom

    robot = robot or load_robot()
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise InputError(f"{path}: not a readable USD stage")
    start, end = int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode())
    prims = [UsdGeom.Xformable(stage.GetPrimAtPath(p)) for p in body_prim_paths(robot)]
    out = np.zeros((end - start + 1, robot.body_count, 3))
    for i in range(start, end + 1):
        for b, prim in enumerate(prims):
            out[i - start, b] = np.array(prim.ComputeLocalToWorldTransform(Usd.TimeCode(i)).ExtractTranslation())
    return out
