"""MuJoCo Warp and Newton's SolverMuJoCo on our MJCF, in the configurations of issue 22 (item 1).

Both engines load robot/assets/biped.xml (or an edited copy), run dt = 4 ms with ``decimation``
physics steps per policy step, start every world in the MJCF's keyframe with PD targets at the
default pose (as ``bench_ours`` does), and time the policy step captured in a CUDA graph on GPU
(plain launches on Warp's CPU device, where both run too: a rehearsal at tiny world counts).

Configurations (the ``config`` field of each JSON record):

- ``shipped``: the MJCF as it is: every geom pair that MuJoCo's filters allow can collide (the
  robot's own links against each other as well as against the floor), default solver
  (Newton, 100 iterations, 50 line-search iterations, pyramidal cone, tolerance 1e-8).
- ``floor_only``: an MJCF copy where robot geoms have contype 1 / conaffinity 0 and the floor
  contype 0 / conaffinity 1, so only robot-floor pairs pass the bit test
  ``(contype_a & conaffinity_b) | (contype_b & conaffinity_a)``: the contact set our engine
  simulates (penalty ground contact; self-collision is detected, not resolved).
- ``floor_only_tuned``: ``floor_only`` with the fastest solver setting of ``TUNING_CANDIDATES``
  (iterations, ls_iterations, cone; timed at the first world count) that keeps "equal accuracy":
  the trajectory of
  ``accuracy_worlds`` worlds over ``accuracy_steps`` policy steps (random initial joint rates
  ~N(0, 0.5) rad/s, the same in both runs) stays within ``tol_root_m`` of the root position and
  ``tol_joint_rad`` of every joint angle of ``floor_only``'s trajectory. Every candidate's
  measured differences are in the record (``tuning_candidates``).
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Timing order: the floor-only rows first (the accuracy check has compiled their kernels already), the shipped MJCF
# last. Its self-collision pairs need collision kernels that nothing else uses (MuJoCo Warp's convex CCD and
# primitive narrowphase: its first step took 12.2 s on the 2-core CPU after the floor-only rows had compiled the rest,
# docs/bench/newton_phases_session34_cpu.json); on an H100 in session 34 the part ran some 430 s past the solver
# tuning without finishing the shipped row at 4,096 worlds, so no Newton row came.
CONFIGS = ("floor_only", "floor_only_tuned", "shipped")


@dataclass(frozen=True)
class SolverTuning:
    """MuJoCo solver settings of one configuration."""

    iterations: int = 100
    """Maximum constraint-solver iterations (MuJoCo's default 100; it stops earlier at tolerance)."""
    ls_iterations: int = 50
    """Maximum line-search iterations per solver iteration (default 50; a compile-time constant in
    MuJoCo Warp, so each value is one more compile)."""
    cone: str = "pyramidal"
    """Friction cone: 'pyramidal' (MuJoCo's default) or 'elliptic'."""

    def label(self) -> str:
        return f"iterations={self.iterations}, ls_iterations={self.ls_iterations}, cone={self.cone}"


DEFAULT_TUNING = SolverTuning()
TUNING_CANDIDATES = (
    SolverTuning(1, 4, "pyramidal"),
    SolverTuning(2, 4, "pyramidal"),
    SolverTuning(4, 8, "pyramidal"),
    SolverTuning(2, 4, "elliptic"),
    SolverTuning(4, 8, "elliptic"),
    SolverTuning(10, 20, "pyramidal"),
)
"""Every one is checked for accuracy; the fastest of those within tolerance (timed) is used."""


@dataclass
class EngineBenchConfig:
    """What :func:`bench_engines` measures."""

    device: str
    """Warp device ('cpu', 'cuda:0')."""
    worlds: list[int]
    """World counts timed per configuration."""
    steps: int
    """Policy steps timed per measurement (after one warm-up step and the graph capture)."""
    decimation: int = 5
    """Physics steps per policy step."""
    dt: float = 0.004
    """Physics timestep [s]."""
    engines: tuple[str, ...] = ("mujoco-warp", "newton-SolverMuJoCo")
    """Engines to time."""
    accuracy_worlds: int = 64
    """Worlds of the equal-accuracy check."""
    accuracy_steps: int = 50
    """Policy steps of the equal-accuracy check (50 = 1 s)."""
    tol_root_m: float = 1.0e-3
    """Largest root-position difference to floor_only's trajectory counted as equal accuracy [m]."""
    tol_joint_rad: float = 1.0e-2
    """Largest joint-angle difference to floor_only's trajectory counted as equal accuracy [rad]."""
    nconmax: int = 48
    """MuJoCo Warp: contacts allocated per world (MuJoCo C finds at most 8 while the robot stands;
    Newton sizes its own)."""
    njmax: int = 192
    """MuJoCo Warp: constraint rows allocated per world."""
    cuda_graph: bool = True
    """On CUDA, capture each policy step in a CUDA graph and time its replays; False times eager launches only.
    Every row also records the eager rate of a few steps before the capture, and the capture's and first replay's
    time (sessions 34-35: Newton's rows at 4,096 worlds never returned from a capture that loaded every imported
    module, while the same steps ran eagerly in seconds; bench/newton_phases.py times the phases on their own)."""
    eager_steps: int = 3
    """Eager policy steps timed after the first one (``eager_world_steps_per_s``), before the capture."""


def floor_only_mjcf(src: Path, dst_dir: Path) -> Path:
    """Write a copy of ``src`` where only robot-floor geom pairs pass MuJoCo's contype/conaffinity
    test (robot geoms 1/0, the floor 0/1); returns its path. The shipped MJCF has no file assets,
    so the copy compiles from any folder."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(src))
    floors = 0
    for g in spec.geoms:
        if g.type == mujoco.mjtGeom.mjGEOM_PLANE:
            g.contype, g.conaffinity = 0, 1
            floors += 1
        else:
            g.contype, g.conaffinity = 1, 0
    if floors != 1:
        raise RuntimeError(f"{src}: expected one floor plane, found {floors}")
    dst = Path(dst_dir) / "biped_floor_only.xml"
    dst.write_text(spec.to_xml())
    return dst


def colliding_pairs(mjcf: Path) -> int:
    """Geom pairs that MuJoCo's filters (parent-child, excludes, contype/conaffinity) let collide."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(mjcf))
    excluded = {int(s) for s in m.exclude_signature}
    n = 0
    for a in range(m.ngeom):
        for b in range(a + 1, m.ngeom):
            ba, bb = int(m.geom_bodyid[a]), int(m.geom_bodyid[b])
            if ba == bb:
                continue
            if not ((m.geom_contype[a] & m.geom_conaffinity[b]) or (m.geom_contype[b] & m.geom_conaffinity[a])):
                continue
            pa, pb = int(m.body_parentid[ba]), int(m.body_parentid[bb])
            if ba != 0 and bb != 0 and (pa == bb or pb == ba):  # parent-child (filterparent)
                continue
            if (min(ba, bb) << 16) + max(ba, bb) in excluded:
                continue
            n += 1
    return n


def quiet_iteration_limit(mjw, model) -> None:
    """A capped solver reaching its iteration limit is the point of the tuned setting: drop that
    warning (one device printf per world and step), keep the contact-overflow ones."""
    try:
        model.opt.warn_overflow = int(model.opt.warn_overflow) & ~int(mjw.OverflowType.ITERATIONS)
    except (AttributeError, TypeError):  # another mujoco_warp version: leave its warnings on
        pass


# ----------------------------------------------------------------------------------------------
# engines: build, perturb, step, read back
# ----------------------------------------------------------------------------------------------
class MujocoWarpSim:
    """MuJoCo Warp (``mujoco_warp``) directly: mjw.put_model / put_data, mjw.step in place."""

    engine = "mujoco-warp"

    def __init__(self, mjcf: Path, world_count: int, tuning: SolverTuning, cfg: EngineBenchConfig):
        import mujoco
        import mujoco_warp as mjw
        import warp as wp

        self.mjw, self.wp, self.device = mjw, wp, cfg.device
        m = mujoco.MjModel.from_xml_path(str(mjcf))
        m.opt.timestep = cfg.dt
        m.opt.iterations = tuning.iterations
        m.opt.ls_iterations = tuning.ls_iterations
        m.opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC if tuning.cone == "elliptic" else mujoco.mjtCone.mjCONE_PYRAMIDAL
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, 0)  # standing; ctrl = the keyframe's PD targets
        mujoco.mj_forward(m, d)
        self.nq, self.W, self.decimation = m.nq, world_count, cfg.decimation
        with wp.ScopedDevice(cfg.device):
            self.m = mjw.put_model(m)
            self.d = mjw.put_data(m, d, nworld=world_count, nconmax=cfg.nconmax, njmax=cfg.njmax)
        quiet_iteration_limit(mjw, self.m)

    def perturb_joint_rates(self, qd: np.ndarray) -> None:
        """Set the hinge rates (W, 20) [rad/s] (the free joint's 6 stay at rest)."""
        v = self.d.qvel.numpy()
        v[:, 6:] = qd
        self.d.qvel.assign(v)

    def policy_step(self) -> None:
        for _ in range(self.decimation):
            self.mjw.step(self.m, self.d)

    def qpos(self) -> np.ndarray:
        """(W, 27): root position (3), root quaternion (4), joint angles (20)."""
        return self.d.qpos.numpy().copy()

    def contacts(self) -> dict:
        nacon = int(self.d.nacon.numpy()[0])
        return {
            "contacts_per_world": nacon / self.W,
            "max_constraint_rows": int(self.d.nefc.numpy().max()),
            "contact_overflow": bool(nacon >= int(self.d.naconmax)),
        }


class NewtonSim:
    """Newton (``newton.ModelBuilder.add_mjcf`` + ``replicate``) stepped by SolverMuJoCo."""

    engine = "newton-SolverMuJoCo"
    _models: dict = {}  # (mjcf, W, device) -> Newton model: the slow part, shared by the tunings

    def __init__(self, mjcf: Path, world_count: int, tuning: SolverTuning, cfg: EngineBenchConfig, lap=None):
        """``lap(name)``, when given, is called as each phase ends ('add_mjcf', 'replicate', 'finalize' when the model
        is built here, then 'solver_init'): bench/newton_phases.py times Newton's start with it."""
        import newton
        import warp as wp

        lap = lap or (lambda name: None)
        self.newton, self.wp, self.device = newton, wp, cfg.device
        key = (str(mjcf), world_count, cfg.device)
        if key not in NewtonSim._models:
            NewtonSim._models.clear()  # one model at a time: 16384 worlds are large
            robot = newton.ModelBuilder()
            newton.solvers.SolverMuJoCo.register_custom_attributes(robot)
            robot.add_mjcf(str(mjcf))
            lap("add_mjcf")
            scene = newton.ModelBuilder()
            newton.solvers.SolverMuJoCo.register_custom_attributes(scene)
            scene.replicate(robot, world_count)  # the MJCF brings its own floor plane
            lap("replicate")
            NewtonSim._models[key] = scene.finalize(device=cfg.device)
            lap("finalize")
        self.model = model = NewtonSim._models[key]
        # Newton sizes its own contact buffers (it raises nconmax to what MuJoCo Warp requires).
        self.solver = newton.solvers.SolverMuJoCo(
            model, iterations=tuning.iterations, ls_iterations=tuning.ls_iterations, cone=tuning.cone
        )
        import mujoco_warp as mjw

        quiet_iteration_limit(mjw, self.solver.mjw_model)
        self.s0, self.s1 = model.state(), model.state()
        self.control = model.control()
        newton.eval_fk(model, model.joint_q, model.joint_qd, self.s0)
        self.W, self.decimation, self.dt = world_count, cfg.decimation, cfg.dt
        lap("solver_init")

    def perturb_joint_rates(self, qd: np.ndarray) -> None:
        v = self.s0.joint_qd.numpy().reshape(self.W, -1)
        v[:, 6:] = qd
        self.s0.joint_qd.assign(v.reshape(-1))

    def policy_step(self) -> None:
        for _ in range(self.decimation):
            self.s0.clear_forces()
            self.solver.step(self.s0, self.s1, self.control, None, self.dt)
            self.s0, self.s1 = self.s1, self.s0

    def qpos(self) -> np.ndarray:
        return self.s0.joint_q.numpy().reshape(self.W, -1).copy()

    def contacts(self) -> dict:
        d = self.solver.mjw_data
        nacon = int(d.nacon.numpy()[0])
        return {
            "contacts_per_world": nacon / self.W,
            "max_constraint_rows": int(d.nefc.numpy().max()),
            "contact_overflow": bool(nacon >= int(d.naconmax)),
        }


ENGINES = {MujocoWarpSim.engine: MujocoWarpSim, NewtonSim.engine: NewtonSim}


# ----------------------------------------------------------------------------------------------
# measurements
# ----------------------------------------------------------------------------------------------
def time_policy_steps(sim, steps: int, cfg: EngineBenchConfig, log=None) -> dict:
    """World-steps/s of ``steps`` policy steps: one CUDA graph per policy step on GPU (two when an odd decimation swaps
    Newton's two states) unless ``cfg.cuda_graph`` is off, plain launches on the CPU. Before any capture: the first step
    (it compiles and loads every module; ``first_step_s``) and ``cfg.eager_steps`` eager steps
    (``eager_world_steps_per_s``). ``log(message)``, when given, hears each phase as it ends, so a run cut short by a
    timeout says where it was."""
    wp = sim.wp
    log = log or (lambda message: None)
    t_first = time.perf_counter()
    sim.policy_step()  # compile and load every module
    wp.synchronize_device(sim.device)
    first_step_s = time.perf_counter() - t_first
    t0 = time.perf_counter()
    for _ in range(cfg.eager_steps):
        sim.policy_step()
    wp.synchronize_device(sim.device)
    eager = cfg.eager_steps * sim.W * sim.decimation / max(time.perf_counter() - t0, 1e-9)
    rec = {"first_step_s": first_step_s, "eager_world_steps_per_s": eager}
    graph = wp.get_device(sim.device).is_cuda and cfg.cuda_graph
    log(f"      first step {first_step_s:.1f} s, {cfg.eager_steps} eager steps {eager:,.0f} world-steps/s"
        + ("; capturing a CUDA graph" if graph else ""))  # fmt: skip
    per_launch = 2 if isinstance(sim, NewtonSim) and sim.decimation % 2 == 1 else 1
    if graph:
        t0 = time.perf_counter()
        # force_module_load=False: the steps above loaded every module a policy step launches. True (what this row
        # passed until session 35) loads every module of every imported package first: with Newton imported, all of
        # its solvers' kernels, compiled for the card. That is the likely reason why Newton's first row never returned
        # within 270-430 s in sessions 34-35, where one eager step of the same model took 1 s (bench/newton_phases.py);
        # not yet confirmed on a card.
        with wp.ScopedCapture(device=sim.device, force_module_load=False) as cap:
            for _ in range(per_launch):
                sim.policy_step()
        rec["graph_capture_s"] = time.perf_counter() - t0
        launch = lambda: wp.capture_launch(cap.graph)  # noqa: E731
        t0 = time.perf_counter()
        launch()
        wp.synchronize_device(sim.device)
        rec["first_graph_launch_s"] = time.perf_counter() - t0
        log(f"      captured in {rec['graph_capture_s']:.1f} s, first replay {rec['first_graph_launch_s']:.2f} s")
    else:
        per_launch = 1
        launch = sim.policy_step
    launches = max(steps // per_launch, 1)
    t0 = time.perf_counter()
    for _ in range(launches):
        launch()
    wp.synchronize_device(sim.device)
    elapsed = time.perf_counter() - t0
    env_steps = launches * per_launch * sim.W / elapsed
    q = sim.qpos()
    return {
        "world_steps_per_s": env_steps * sim.decimation,
        "env_steps_per_s": env_steps,
        "cuda_graph": bool(graph),
        **rec,
        "finite": bool(np.isfinite(q).all()),
        "root_height_m_mean": float(q[:, 2].mean()),
        **sim.contacts(),
    }


def trajectory(cls, mjcf: Path, tuning: SolverTuning, cfg: EngineBenchConfig) -> np.ndarray:
    """qpos (steps + 1, W, 27) from the keyframe with joint rates ~N(0, 0.5) rad/s (seed 0)."""
    sim = cls(mjcf, cfg.accuracy_worlds, tuning, cfg)
    rng = np.random.default_rng(0)
    sim.perturb_joint_rates(rng.normal(0.0, 0.5, (cfg.accuracy_worlds, 20)))
    out = [sim.qpos()]
    for _ in range(cfg.accuracy_steps):
        sim.policy_step()
        out.append(sim.qpos())
    return np.stack(out)


def trajectory_difference(a: np.ndarray, b: np.ndarray) -> dict:
    """Largest differences of two (T, W, 27) qpos trajectories: root position [m], joints [rad]."""
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        return {"max_root_pos_diff_m": float("inf"), "max_joint_diff_rad": float("inf")}
    return {
        "max_root_pos_diff_m": float(np.linalg.norm(a[..., :3] - b[..., :3], axis=-1).max()),
        "max_joint_diff_rad": float(np.abs(a[..., 7:] - b[..., 7:]).max()),
    }


def accurate_tunings(cls, mjcf: Path, cfg: EngineBenchConfig, log=print) -> tuple[list[SolverTuning], list[dict]]:
    """The TUNING_CANDIDATES whose trajectory stays within tolerance of the default solver's, and a
    record of every candidate's measured differences."""
    ref = trajectory(cls, mjcf, DEFAULT_TUNING, cfg)
    tried: list[dict] = []
    ok_list: list[SolverTuning] = []
    for cand in TUNING_CANDIDATES:
        t0 = time.perf_counter()
        try:
            diff = trajectory_difference(trajectory(cls, mjcf, cand, cfg), ref)
        except Exception as err:  # an engine may refuse a setting: note it and go on
            tried.append({"tuning": cand.label(), "error": f"{type(err).__name__}: {err}"})
            continue
        ok = diff["max_root_pos_diff_m"] <= cfg.tol_root_m and diff["max_joint_diff_rad"] <= cfg.tol_joint_rad
        tried.append({"tuning": cand.label(), **diff, "within_tolerance": bool(ok)})
        if ok:
            ok_list.append(cand)
        log(
            f"    {cls.engine} {cand.label()}: root {diff['max_root_pos_diff_m']:.2e} m, "
            f"joints {diff['max_joint_diff_rad']:.2e} rad -> {'ok' if ok else 'no'} ({time.perf_counter() - t0:.0f} s)"
        )
    return ok_list, tried


def fastest_tuning(cls, mjcf: Path, world_count: int, cands, tried: list[dict], cfg: EngineBenchConfig, log=print):
    """Time every accurate candidate at ``world_count`` (a quarter of the steps) and return the
    fastest; the rates go into its ``tried`` entry."""
    best, best_rate = None, 0.0
    for cand in cands:
        try:
            sim = cls(mjcf, world_count, cand, cfg)
            rate = time_policy_steps(sim, max(cfg.steps // 4, 5), cfg, log)["world_steps_per_s"]
        except Exception as err:
            rate, note = 0.0, f"{type(err).__name__}: {err}"
        else:
            note = None
        for t in tried:
            if t.get("tuning") == cand.label():
                t[f"trial_world_steps_per_s_at_{world_count}"] = rate
                if note:
                    t["trial_error"] = note
        log(f"    {cls.engine} {cand.label()}: {rate:,.0f} world-steps/s at {world_count} worlds (trial)")
        if rate > best_rate:
            best, best_rate = cand, rate
    return best


def bench_engines(cfg: EngineBenchConfig, add, log=print) -> None:
    """Time every engine of ``cfg.engines`` in the three CONFIGS at every world count; ``add(record,
    world_count, wall_s)`` receives each record as it is measured (the caller saves as it goes)."""
    import warp as wp

    from robotmdm.robot.description import MJCF_PATH

    tmp = Path(tempfile.mkdtemp(prefix="robotmdm_engines_"))
    floor = floor_only_mjcf(MJCF_PATH, tmp)
    pairs = {"shipped": colliding_pairs(MJCF_PATH), "floor_only": colliding_pairs(floor)}
    pairs["floor_only_tuned"] = pairs["floor_only"]
    for engine in cfg.engines:
        cls = ENGINES[engine]
        try:
            __import__("mujoco_warp" if engine == "mujoco-warp" else "newton")
        except ImportError as err:
            for config in CONFIGS:
                for w in cfg.worlds:
                    add({"engine": engine, "config": config, "skipped": f"not installed: {err}"}, w, 0.0)
            continue
        t0 = time.perf_counter()
        try:
            accurate, tried = accurate_tunings(cls, floor, cfg, log)
        except Exception as err:
            accurate, tried = [], [{"error": f"{type(err).__name__}: {err}"}]
        accuracy = {
            "accuracy_check": {
                "worlds": cfg.accuracy_worlds,
                "policy_steps": cfg.accuracy_steps,
                "initial_joint_rate_std_radps": 0.5,
                "tol_root_m": cfg.tol_root_m,
                "tol_joint_rad": cfg.tol_joint_rad,
                "reference": "floor_only, " + DEFAULT_TUNING.label(),
                "selection": "the fastest candidate within tolerance, timed at the first world count",
                "wall_s": time.perf_counter() - t0,
            },
            "tuning_candidates": tried,
        }
        tuned = None
        for w in cfg.worlds:  # world count outer: Newton's model of each MJCF is built once per count
            for config in CONFIGS:
                mjcf = MJCF_PATH if config == "shipped" else floor
                t0 = time.perf_counter()
                if config == "floor_only_tuned" and tuned is None and accurate:
                    tuned = fastest_tuning(cls, floor, w, accurate, tried, cfg, log)
                tuning = tuned if config == "floor_only_tuned" else DEFAULT_TUNING
                base = {
                    "engine": engine,
                    "config": config,
                    "colliding_geom_pairs": pairs[config],
                    "solver": None if tuning is None else tuning.label(),
                }
                if config == "floor_only_tuned":
                    base.update(accuracy)
                if tuning is None:
                    rec = {**base, "skipped": "no tuning candidate within tolerance (see tuning_candidates)"}
                else:
                    try:
                        log(f"    {engine} {config} at {w} worlds")
                        rec = {**base, **time_policy_steps(cls(mjcf, w, tuning, cfg), cfg.steps, cfg, log)}
                    except Exception as err:  # one failed configuration must not lose the others
                        rec = {**base, "skipped": f"{type(err).__name__}: {err}"}
                add(rec, w, time.perf_counter() - t0)
                wp.synchronize_device(cfg.device)
    NewtonSim._models.clear()
