"""The robot description, read from the MJCF file by MuJoCo's own compiler.

The MJCF file (``robot/assets/biped.xml``) is the single source of truth; this module compiles it
with ``mujoco.MjModel`` (no hand-written XML parsing) and exposes plain numpy arrays that the Warp
kernels, the motion code and the renderer share.

Indexing: bodies are numbered 0..body_count-1 without MuJoCo's world body (our body ``b`` is
MuJoCo body ``b + 1``); body 0 is the floating root (the torso). Every other body is moved by
exactly one hinge joint, joint ``j`` moving body ``j + 1``, in the MJCF's depth-first order, which
is also the actuator order and the column order of the motion representation.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import InputError

MJCF_PATH = Path(__file__).resolve().parent / "assets" / "biped.xml"

GEOM_SPHERE = 0
GEOM_CAPSULE = 1
GEOM_BOX = 2
"""Collision shape types used in :class:`RobotDescription.shape_type`."""

ACTUATOR_CLASS_LEG = 0
ACTUATOR_CLASS_ARM = 1
"""Actuator classes: Unitree A1-class leg motors, Dynamixel XH540-class arm and neck servos."""


@dataclass(frozen=True)
class RobotDescription:
    """Static description of the robot. Lengths [m], masses [kg], angles [rad], times [s].

    Quaternions are (w, x, y, z), as in MuJoCo.
    """

    name: str
    body_names: list[str]
    """Body names, shape (body_count,)."""
    body_parent: np.ndarray
    """Parent body index, -1 for the root, shape (body_count,), int."""
    body_pos: np.ndarray
    """Body frame origin in the parent's frame [m], shape (body_count, 3)."""
    body_quat: np.ndarray
    """Body frame orientation in the parent's frame, shape (body_count, 4)."""
    body_mass: np.ndarray
    """Body masses [kg], shape (body_count,)."""
    body_com: np.ndarray
    """Centre of mass in the body frame [m], shape (body_count, 3)."""
    body_inertia: np.ndarray
    """Principal moments of inertia about the CoM [kg m^2], shape (body_count, 3)."""
    body_iquat: np.ndarray
    """Orientation of the principal inertia frame in the body frame, shape (body_count, 4)."""
    joint_names: list[str]
    """Hinge joint names, shape (joint_count,)."""
    joint_body: np.ndarray
    """Body moved by each hinge, shape (joint_count,), int."""
    joint_axis: np.ndarray
    """Hinge axis in the body frame (unit), shape (joint_count, 3)."""
    joint_pos: np.ndarray
    """Hinge anchor in the body frame [m], shape (joint_count, 3)."""
    joint_range: np.ndarray
    """Joint position limits [rad], shape (joint_count, 2)."""
    joint_damping: np.ndarray
    """Viscous joint damping [N m s/rad], shape (joint_count,)."""
    joint_armature: np.ndarray
    """Reflected rotor inertia [kg m^2], shape (joint_count,)."""
    actuator_kp: np.ndarray
    """PD position gain [N m/rad], shape (joint_count,)."""
    actuator_kd: np.ndarray
    """PD velocity gain [N m s/rad], shape (joint_count,)."""
    actuator_torque_limit: np.ndarray
    """Peak torque [N m], shape (joint_count,)."""
    actuator_max_speed: np.ndarray
    """No-load speed of the torque-speed envelope [rad/s], shape (joint_count,)."""
    actuator_class: np.ndarray
    """ACTUATOR_CLASS_LEG or ACTUATOR_CLASS_ARM, shape (joint_count,), int."""
    shape_names: list[str]
    """Collision shape names, shape (shape_count,)."""
    shape_body: np.ndarray
    """Body of each collision shape, shape (shape_count,), int."""
    shape_type: np.ndarray
    """GEOM_SPHERE, GEOM_CAPSULE or GEOM_BOX, shape (shape_count,), int."""
    shape_pos: np.ndarray
    """Shape centre in the body frame [m], shape (shape_count, 3)."""
    shape_quat: np.ndarray
    """Shape orientation in the body frame, shape (shape_count, 4). Capsules lie along local z."""
    shape_size: np.ndarray
    """Sphere (radius, 0, 0); capsule (radius, half length, 0); box (half x, half y, half z) [m],
    shape (shape_count, 3)."""
    shape_friction: np.ndarray
    """Sliding friction coefficient, shape (shape_count,)."""
    shape_rgba: np.ndarray
    """Display colour, shape (shape_count, 4)."""
    allowed_body_pairs: frozenset[tuple[int, int]]
    """Body pairs (i < j) allowed to touch: parent-child pairs and the MJCF's contact excludes."""
    default_root_pos: np.ndarray
    """Root position of the standing keyframe [m], shape (3,)."""
    default_root_quat: np.ndarray
    """Root orientation of the standing keyframe, shape (4,)."""
    default_joint_pos: np.ndarray
    """Joint positions of the standing keyframe [rad], shape (joint_count,)."""
    timestep: float
    """The MJCF's physics timestep [s]."""
    mjcf_path: Path = field(default=MJCF_PATH)

    @property
    def body_count(self) -> int:
        return len(self.body_names)

    @property
    def joint_count(self) -> int:
        return len(self.joint_names)

    @property
    def shape_count(self) -> int:
        return len(self.shape_names)

    @property
    def total_mass(self) -> float:
        """Total mass [kg]."""
        return float(self.body_mass.sum())

    @property
    def lower_body_dofs(self) -> np.ndarray:
        """Joint indices of the 10 leg DoFs (hips, knees, ankles)."""
        return np.flatnonzero(self.actuator_class == ACTUATOR_CLASS_LEG)

    @property
    def upper_body_dofs(self) -> np.ndarray:
        """Joint indices of the 10 arm and neck DoFs."""
        return np.flatnonzero(self.actuator_class == ACTUATOR_CLASS_ARM)

    @property
    def foot_bodies(self) -> np.ndarray:
        """Body indices of the two feet (left, right)."""
        return np.array([self.body_names.index("left_foot"), self.body_names.index("right_foot")])

    def body_index(self, name: str) -> int:
        try:
            return self.body_names.index(name)
        except ValueError:
            raise InputError(f"unknown body {name!r}; bodies: {', '.join(self.body_names)}") from None

    def self_collision_pairs(self) -> np.ndarray:
        """Shape pairs (i < j) on bodies that are not allowed to touch, shape (pair_count, 2)."""
        pairs = []
        for a in range(self.shape_count):
            for b in range(a + 1, self.shape_count):
                ba, bb = int(self.shape_body[a]), int(self.shape_body[b])
                if ba == bb or (min(ba, bb), max(ba, bb)) in self.allowed_body_pairs:
                    continue
                pairs.append((a, b))
        return np.array(pairs, dtype=np.int32).reshape(-1, 2)

    def mujoco_model(self):
        """A fresh ``mujoco.MjModel`` compiled from the same MJCF file."""
        import mujoco

        return mujoco.MjModel.from_xml_path(str(self.mjcf_path))


def _compile(path: Path):
    import mujoco

    if not path.is_file():
        raise InputError(f"{path}: robot description not found")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:  # MuJoCo reports XML and compile errors as ValueError
        raise InputError(f"{path}: {str(err).splitlines()[0]}") from None


@functools.lru_cache(maxsize=4)
def load_robot(path: str | Path | None = None) -> RobotDescription:
    """Compile the MJCF at ``path`` (default: the shipped biped) into a :class:`RobotDescription`."""
    import mujoco

    path = Path(path) if path is not None else MJCF_PATH
    m = _compile(path)
    if m.nbody < 2 or m.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
        raise InputError(f"{path}: the first joint must be the root's free joint")
    hinge_ids = list(range(1, m.njnt))
    if any(m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE for j in hinge_ids):
        raise InputError(f"{path}: every joint but the root must be a hinge")
    if m.nbody - 2 != len(hinge_ids) or any(m.jnt_bodyid[j] != j + 1 for j in hinge_ids):
        raise InputError(f"{path}: every non-root body must carry exactly one hinge, in tree order")
    if m.nu != len(hinge_ids) or any(m.actuator_trnid[a, 0] != a + 1 for a in range(m.nu)):
        raise InputError(f"{path}: one position actuator per hinge, in joint order, is required")

    nb = m.nbody - 1  # drop the world body
    name = lambda obj, i: mujoco.mj_id2name(m, obj, i)
    body_parent = m.body_parentid[1:].astype(np.int64) - 1  # root's parent (world) becomes -1

    # Position actuators: force = gain * ctrl + bias1 * q + bias2 * qd, gain = kp, bias = (0, -kp, -kv).
    kp = m.actuator_gainprm[:, 0].copy()
    kd = -m.actuator_biasprm[:, 2].copy()
    torque_limit = np.maximum(np.abs(m.actuator_forcerange[:, 0]), np.abs(m.actuator_forcerange[:, 1]))
    if m.nuser_actuator < 2:
        raise InputError(f"{path}: actuators need user data 'max_speed_rad_s class_id'")
    max_speed = m.actuator_user[:, 0].copy()
    act_class = m.actuator_user[:, 1].astype(np.int64)

    collides = lambda g: m.geom_bodyid[g] > 0 and (m.geom_contype[g] | m.geom_conaffinity[g])
    geom_ids = [g for g in range(m.ngeom) if collides(g)]
    type_map = {
        int(mujoco.mjtGeom.mjGEOM_SPHERE): GEOM_SPHERE,
        int(mujoco.mjtGeom.mjGEOM_CAPSULE): GEOM_CAPSULE,
        int(mujoco.mjtGeom.mjGEOM_BOX): GEOM_BOX,
    }
    shape_type = []
    for g in geom_ids:
        t = int(m.geom_type[g])
        if t not in type_map:
            raise InputError(f"{path}: geom {name(mujoco.mjtObj.mjOBJ_GEOM, g)!r}: only sphere, capsule, box")
        shape_type.append(type_map[t])
    shape_size = m.geom_size[geom_ids].copy()
    shape_size[np.array(shape_type) == GEOM_SPHERE, 1:] = 0.0
    shape_size[np.array(shape_type) == GEOM_CAPSULE, 2] = 0.0

    allowed = set()
    for b in range(1, nb):
        allowed.add((int(body_parent[b]), b))
    for p in range(m.nexclude):
        signature = int(m.exclude_signature[p])
        b1, b2 = (signature >> 16) - 1, (signature & 0xFFFF) - 1
        allowed.add((min(b1, b2), max(b1, b2)))

    bodies_with_shape = {int(m.geom_bodyid[g]) - 1 for g in geom_ids}
    missing = [name(mujoco.mjtObj.mjOBJ_BODY, b + 1) for b in range(nb) if b not in bodies_with_shape]
    if missing:
        raise InputError(f"{path}: bodies without collision geometry: {', '.join(missing)}")

    key = m.key_qpos[0] if m.nkey > 0 else m.qpos0
    return RobotDescription(
        name=str(name(mujoco.mjtObj.mjOBJ_MODEL, 0) or path.stem),
        body_names=[name(mujoco.mjtObj.mjOBJ_BODY, b + 1) for b in range(nb)],
        body_parent=body_parent,
        body_pos=m.body_pos[1:].copy(),
        body_quat=m.body_quat[1:].copy(),
        body_mass=m.body_mass[1:].copy(),
        body_com=m.body_ipos[1:].copy(),
        body_inertia=m.body_inertia[1:].copy(),
        body_iquat=m.body_iquat[1:].copy(),
        joint_names=[name(mujoco.mjtObj.mjOBJ_JOINT, j) for j in hinge_ids],
        joint_body=m.jnt_bodyid[hinge_ids].astype(np.int64) - 1,
        joint_axis=m.jnt_axis[hinge_ids].copy(),
        joint_pos=m.jnt_pos[hinge_ids].copy(),
        joint_range=m.jnt_range[hinge_ids].copy(),
        joint_damping=m.dof_damping[6:].copy(),
        joint_armature=m.dof_armature[6:].copy(),
        actuator_kp=kp,
        actuator_kd=kd,
        actuator_torque_limit=torque_limit,
        actuator_max_speed=max_speed,
        actuator_class=act_class,
        shape_names=[name(mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}" for g in geom_ids],
        shape_body=m.geom_bodyid[geom_ids].astype(np.int64) - 1,
        shape_type=np.array(shape_type, dtype=np.int64),
        shape_pos=m.geom_pos[geom_ids].copy(),
        shape_quat=m.geom_quat[geom_ids].copy(),
        shape_size=shape_size,
        shape_friction=m.geom_friction[geom_ids, 0].copy(),
        shape_rgba=m.geom_rgba[geom_ids].copy(),
        allowed_body_pairs=frozenset(allowed),
        default_root_pos=np.array(key[0:3], dtype=np.float64),
        default_root_quat=np.array(key[3:7], dtype=np.float64),
        default_joint_pos=np.array(key[7:], dtype=np.float64),
        timestep=float(m.opt.timestep),
        mjcf_path=path,
    )
