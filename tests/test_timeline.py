"""Timelines (windows joined at the seams) and constraints by masked denoising (keyframes, a fixed body,
a root path) on tiny MDMs on the CPU."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import cli
from robotmdm.learn.diffusion.editing import Constraints, Keyframe, RootPath, Window, WindowPlan, sample_plan
from robotmdm.learn.diffusion.generate import sample_motions
from robotmdm.learn.diffusion.mdm import MDM, MDMConfig
from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, SchedulerConfig
from robotmdm.learn.diffusion.text_encoder import EMBED_DIM, EmbeddingCache
from robotmdm.learn.diffusion.timeline import (
    Segment,
    body_columns,
    parse_keyframes,
    parse_root_path,
    parse_timeline,
    plan_windows,
    segment_frames,
)
from robotmdm.learn.diffusion.train_mdm import TrainClip, TrainMDMConfig, train_mdm
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, JOINT_VEL, ROOT_VEL_XY, Motion, states_from_features

TINY = MDMConfig(d_model=32, num_layers=1, num_heads=2, ff_dim=64, dropout=0.0, max_frames=60)
TEXTS = ["a robot waves", "a robot walks forward", "a robot squats"]


def _random_mdm(seed: int = 0) -> tuple[MDM, DiffusionScheduler]:
    torch.manual_seed(seed)
    model = MDM(TINY).eval()
    model.normalizer.mean.normal_(0.0, 0.1)
    model.normalizer.std.uniform_(0.2, 0.5)
    return model, DiffusionScheduler(SchedulerConfig(num_train_timesteps=20))


def _constant_denoiser(model: MDM, values: torch.Tensor) -> None:
    """x0 prediction = values[text row] (normalised) on every frame: a denoiser whose windows disagree."""

    def guided_x0(x_t, t, text_emb, mask, guidance):
        row = text_emb[:, 0].round().long()
        return values[row][:, None, :].expand_as(x_t) * mask[..., None]

    model.guided_x0 = guided_x0


def _plan(ranges, max_frames, transition, method, batch=1):
    windows = []
    for b in range(batch):
        windows += plan_windows(ranges, list(range(len(ranges))), max_frames, transition, method, b)
    return WindowPlan(ranges[-1][1], batch, windows, method)


# ---------------------------------------------------------------------------------------------- parsing
def test_parse_timeline_inline_json_csv(tmp_path):
    segs = parse_timeline("0-4: a person walks forward; 4-7: a person waves with the right hand;7-12.5: sits")
    assert [(s.start_s, s.end_s, s.text) for s in segs] == [
        (0.0, 4.0, "a person walks forward"),
        (4.0, 7.0, "a person waves with the right hand"),
        (7.0, 12.5, "sits"),
    ]
    (tmp_path / "t.json").write_text(json.dumps({"segments": [{"start_s": 0, "end_s": 2, "text": "wave"}]}))
    assert parse_timeline(str(tmp_path / "t.json")) == [Segment(0.0, 2.0, "wave")]
    (tmp_path / "t.csv").write_text('start_s,end_s,text\n0,1.5,walk\n1.5,3,"turn, then wave"\n')
    assert parse_timeline(str(tmp_path / "t.csv"))[1] == Segment(1.5, 3.0, "turn, then wave")
    assert segment_frames(segs, 30.0) == [(0, 120), (120, 210), (210, 375)]
    for bad, msg in [
        ("1-4: walk", "start at 0"),
        ("0-4: walk; 5-6: wave", "previous one ends"),
        ("0-4: walk; 4-3: wave", "before it starts"),
        ("0-4: ", "empty"),
        ("walk for four seconds", "START-END"),
        (str(tmp_path / "missing.json"), "not found"),
    ]:
        with pytest.raises(InputError, match=msg):
            parse_timeline(bad)


def test_plan_windows_cover_fit_and_crossfade():
    ranges = [(0, 45), (45, 200), (200, 230)]  # the middle segment needs several 60-frame windows
    for method in ("blend", "continue"):
        plan = _plan(ranges, 60, 20, method)
        plan.validate(60)
        assert all(w.length <= 60 for w in plan.windows)
        assert {w.text for w in plan.windows} == {0, 1, 2}
    plan = _plan(ranges, 60, 20, "blend")
    total = np.zeros(230)
    for w in plan.windows:
        assert np.all(w.weight > 0)
        total[w.start : w.start + w.length] += w.weight
    np.testing.assert_allclose(total, 1.0, atol=1e-12)  # crossfades sum to one: x0 is a convex blend
    # A long transition next to a short segment: the overlap there shrinks to half the shorter piece less
    # a frame, so the 16-frame segment still reaches weight 1 in its middle and no frame is in three windows.
    short = _plan([(0, 50), (50, 66), (66, 120)], 60, 40, "blend")
    total = np.zeros(120)
    for w in short.windows:
        total[w.start : w.start + w.length] += w.weight
    np.testing.assert_allclose(total, 1.0, atol=1e-12)
    mid = next(w for w in short.windows if w.text == 1)
    assert (mid.start, mid.length) == (50 - 7, 16 + 2 * 7) and np.all(mid.weight[14:16] == 1.0)
    cont = _plan(ranges, 60, 20, "continue")
    assert cont.windows[0].context == 0 and all(w.context == 20 for w in cont.windows[1:])
    with pytest.raises(InputError, match="no room"):
        plan_windows(ranges, [0, 1, 2], 60, 60, "blend")


def test_parse_constraints(tmp_path):
    fps, n = 30.0, 150
    pose = {"joints": {"left_knee": 0.8, "right_elbow": -0.5}, "root_height": 0.4}
    (tmp_path / "pose.json").write_text(json.dumps(pose))
    f = np.zeros((40, FEATURE_DIM), np.float32)
    f[:, JOINT_POS] = np.linspace(0, 0.5, 40)[:, None]
    f[:, 0] = 0.45
    Motion(features=f).save(tmp_path / "m.npz")
    kfs = parse_keyframes([f"1.0={tmp_path / 'pose.json'}", f"2={tmp_path / 'm.npz'}:30"], fps, n)
    assert [k.frame for k in kfs] == [30, 60]
    assert kfs[0].columns.sum() == 3 and kfs[0].values[JOINT_POS.start + 3] == 0.8
    np.testing.assert_allclose(kfs[1].values[JOINT_POS], f[30, JOINT_POS])
    (tmp_path / "k.json").write_text(
        json.dumps({"keyframes": [{"time_s": 0.5, "joints": [0.1] * 20}, {"time_s": 4, "motion": "m.npz"}]})
    )
    assert [k.frame for k in parse_keyframes([str(tmp_path / "k.json")], fps, n)] == [15, 120]
    for bad, msg in [
        ("9=" + str(tmp_path / "pose.json"), "outside"),
        ("x=a.npz", "not a time"),
        ("1=nope.npz", "not found"),
    ]:
        with pytest.raises(InputError, match=msg):
            parse_keyframes([bad], fps, n)
    (tmp_path / "bad.json").write_text(json.dumps({"joints": {"tail": 1.0}}))
    with pytest.raises(InputError, match="unknown joint"):
        parse_keyframes([f"1={tmp_path / 'bad.json'}"], fps, n)

    rp = parse_root_path("0:0,0; 2:1.0,0; 4:1.5,1.0", fps, n)
    assert rp.frames.tolist() == [60, 120] and rp.xy.tolist() == [[1.0, 0.0], [1.5, 1.0]]
    (tmp_path / "p.json").write_text(json.dumps({"waypoints": [[1, 0.5, 0], [3, 1, 0]]}))
    (tmp_path / "p.csv").write_text("t,x,y\n1,0.5,0\n3,1,0\n")
    assert parse_root_path(str(tmp_path / "p.json"), fps, n).frames.tolist() == [30, 90]
    assert parse_root_path(str(tmp_path / "p.csv"), fps, n).xy.tolist() == [[0.5, 0.0], [1.0, 0.0]]
    for bad, msg in [("0:1,0", "starts at"), ("9:1,0", "outside"), ("1,0", "TIME:X,Y")]:
        with pytest.raises(InputError, match=msg):
            parse_root_path(bad, fps, n)
    lower, upper = body_columns("lower"), body_columns("upper")
    assert not (lower & upper).any() and lower[ROOT_VEL_XY].all() and upper[JOINT_VEL.start + 19]


# ---------------------------------------------------------------------------------------------- sampler
def test_one_window_plan_is_the_plain_sampler():
    model, sched = _random_mdm()
    emb = torch.nn.functional.normalize(torch.randn(1, EMBED_DIM), dim=-1)
    plain = sample_motions(model, sched, emb, 50, 2.5, torch.Generator().manual_seed(4), steps=10)
    plan = WindowPlan(50, 1, [Window(0, 0, 50, 0, np.ones(50))])
    ours = sample_plan(model, sched, plan, emb, 2.5, torch.Generator().manual_seed(4), steps=10)
    torch.testing.assert_close(ours, plain, atol=1e-5, rtol=1e-5)
    # --guidance-interval: the same scale schedule as the plain sampler's (which tests/test_guidance_interval.py
    # checks against a reverse loop written by hand), and a different motion from the every-step one.
    kw = dict(steps=10, guidance_interval=(0.5, 1.0))
    plain_i = sample_motions(model, sched, emb, 50, 2.5, torch.Generator().manual_seed(4), **kw)
    ours_i = sample_plan(model, sched, plan, emb, 2.5, torch.Generator().manual_seed(4), **kw)
    torch.testing.assert_close(ours_i, plain_i, atol=1e-5, rtol=1e-5)
    assert (ours_i - ours).abs().max() > 1e-3


def test_seams_blend_crossfades_where_a_hard_cut_jumps():
    """Two windows that predict different constant poses: a hard cut steps at the seam, the blend ramps
    linearly over the 2h-frame overlap, so no frame-to-frame change exceeds step / (2h)."""
    model, sched = _random_mdm()
    values = torch.zeros(2, FEATURE_DIM)
    values[1, JOINT_POS] = 1.0  # normalised units
    _constant_denoiser(model, values)
    emb = torch.zeros(2, EMBED_DIM)
    emb[1, 0] = 1.0
    ranges = [(0, 50), (50, 100)]
    std = model.normalizer.std[JOINT_POS]
    for transition in (0, 20):
        x = sample_plan(model, sched, _plan(ranges, 60, transition, "blend"), emb, steps=5)[0]
        q = (x[:, JOINT_POS] - model.normalizer.mean[JOINT_POS]) / std  # back to normalised: 0 -> 1
        jump = (q[1:] - q[:-1]).abs().max().item()
        if transition == 0:
            assert jump == pytest.approx(1.0, abs=1e-5)
        else:
            assert jump <= 1.0 / transition + 1e-5
            torch.testing.assert_close(q[39], torch.zeros(20), atol=1e-5, rtol=0)  # before the overlap
            torch.testing.assert_close(q[60], torch.ones(20), atol=1e-5, rtol=0)  # after it
    # 'continue' copies the previous window's frames into its context, then moves on.
    x = sample_plan(model, sched, _plan(ranges, 60, 20, "continue"), emb, steps=5)[0]
    q = (x[:, JOINT_POS] - model.normalizer.mean[JOINT_POS]) / std
    torch.testing.assert_close(q[:50], torch.zeros(50, 20), atol=1e-5, rtol=0)
    torch.testing.assert_close(q[50:], torch.ones(50, 20), atol=1e-5, rtol=0)


def test_limit_seams_keeps_the_seam_under_the_joint_speed_limits():
    """A pose switch at a seam faster than the arm servos (a 1.2 rad step of the elbow in one frame, as
    the denoiser makes where two prompts meet): after limit_seams every joint is within 0.9 of its top
    speed around the seam, frames away from it are untouched, the velocity columns follow the positions,
    and a seam that already holds the limits is left as it is."""
    from robotmdm.learn.diffusion.timeline import SeamLimitConfig, limit_seams
    from robotmdm.robot.description import load_robot
    from robotmdm.robot.motion import joint_velocities

    fps, n, seam = 30.0, 240, 120
    vmax = load_robot().actuator_max_speed
    t = np.arange(n) / fps
    f = np.zeros((n, FEATURE_DIM), np.float32)
    q = 0.2 * np.sin(2 * np.pi * 0.4 * t[:, None] + np.arange(20))  # slow: at most 0.5 rad/s
    q[seam:, 17] += 1.2  # right elbow
    f[:, JOINT_POS], f[:, JOINT_VEL] = q, joint_velocities(q, fps)
    assert np.abs(f[:, JOINT_VEL]).max(axis=0)[17] > 10 * vmax[17] / 4.8
    out, moved = limit_seams(f, [seam], fps, SeamLimitConfig(half_width_s=1.0))
    v = joint_velocities(out[:, JOINT_POS].astype(np.float64), fps)
    assert np.all(np.abs(v[seam - 24 : seam + 24]) <= 0.9 * vmax + 1e-3)
    assert 0.3 < moved[0] <= 0.6  # the step becomes a ramp: half of it on each side at most
    np.testing.assert_array_equal(out[: seam - 30], f[: seam - 30])
    np.testing.assert_array_equal(out[seam + 30 :], f[seam + 30 :])
    np.testing.assert_allclose(out[seam - 5 : seam + 5, JOINT_VEL], v[seam - 5 : seam + 5], atol=1e-4)
    smooth = f.copy()
    smooth[:, JOINT_POS.start + 17] -= 1.2 * (np.arange(n) >= seam)  # the slow motion alone
    smooth[:, JOINT_VEL] = joint_velocities(smooth[:, JOINT_POS].astype(np.float64), fps)
    same, _ = limit_seams(smooth, [seam], fps)
    np.testing.assert_allclose(same, smooth, atol=1e-6)
    raw, _ = limit_seams(f, [seam], fps, SeamLimitConfig(speed_fraction=0.0))
    np.testing.assert_array_equal(raw, f)


def test_timeline_batch_is_seeded_and_finite():
    model, sched = _random_mdm()
    emb = torch.nn.functional.normalize(torch.randn(3, EMBED_DIM), dim=-1)
    plan = _plan([(0, 40), (40, 130), (130, 150)], 60, 20, "blend", batch=2)
    a = sample_plan(model, sched, plan, emb, generator=torch.Generator().manual_seed(1), steps=4)
    b = sample_plan(model, sched, plan, emb, generator=torch.Generator().manual_seed(1), steps=4)
    assert a.shape == (2, 150, FEATURE_DIM) and torch.isfinite(a).all()
    torch.testing.assert_close(a, b)
    assert (a[0] - a[1]).abs().max() > 1e-3  # two timelines of one batch get their own noise


def test_keyframes_are_reached_with_consistent_velocities():
    model, sched = _random_mdm()
    emb = torch.nn.functional.normalize(torch.randn(2, EMBED_DIM), dim=-1)
    rng = np.random.default_rng(0)
    kfs = []
    for frame in (25, 70, 75, 110):
        v = np.zeros(FEATURE_DIM)
        v[JOINT_POS] = rng.uniform(-0.8, 0.8, 20)
        cols = np.zeros(FEATURE_DIM, dtype=bool)
        cols[JOINT_POS] = True
        kfs.append(Keyframe(frame, v, cols))
    c = Constraints(keyframes=kfs)
    plan = _plan([(0, 60), (60, 120)], 60, 20, "blend")
    x = sample_plan(model, sched, plan, emb, steps=10, constraints=[c])[0].double().numpy()
    for k in kfs:
        rms = np.degrees(np.sqrt(np.mean((x[k.frame, JOINT_POS] - k.values[JOINT_POS]) ** 2)))
        assert rms < 2.0, (k.frame, rms)
    # With a denoiser that predicts a constant pose, the motion is that pose plus the Gaussian
    # corrections, and the velocity columns are their time derivative.
    _constant_denoiser(model, torch.zeros(2, FEATURE_DIM))
    x = sample_plan(model, sched, plan, torch.zeros(2, EMBED_DIM), steps=3, constraints=[c])[0].double().numpy()
    q, qd = x[:, JOINT_POS], x[:, JOINT_VEL]
    np.testing.assert_allclose(q[[k.frame for k in kfs]], np.stack([k.values[JOINT_POS] for k in kfs]), atol=1e-5)
    qd_ref = np.gradient(q, 1 / 30.0, axis=0)
    base_qd = model.normalizer.mean[JOINT_VEL].double().numpy()
    np.testing.assert_allclose(qd - base_qd, qd_ref, atol=0.05 * np.abs(qd_ref).max())


def test_root_path_waypoints_within_5_cm():
    model, sched = _random_mdm(1)
    emb = torch.nn.functional.normalize(torch.randn(2, EMBED_DIM), dim=-1)
    path = RootPath(np.array([30, 75, 119]), np.array([[0.4, 0.0], [0.9, 0.3], [1.2, 0.8]]))
    plan = _plan([(0, 60), (60, 120)], 60, 20, "blend")
    x = sample_plan(model, sched, plan, emb, steps=10, constraints=[Constraints(root_path=path)])[0].numpy()
    xy = states_from_features(x.astype(np.float64)).root_pos[:, :2]  # the motion format's own integrator
    err = np.linalg.norm(xy[path.frames] - path.xy, axis=1)
    assert err.max() < 0.05, err
    # The heading at each waypoint points along the path's chord (the origin, then the waypoints).
    psi = np.concatenate([[0.0], np.cumsum(x[:-1, 3].astype(np.float64)) / 30.0])
    pts = np.concatenate([[[0.0, 0.0]], path.xy])
    chord = pts[[2, 3, 3]] - pts[[0, 1, 2]]
    want = np.arctan2(chord[:, 1], chord[:, 0])
    assert np.abs(np.angle(np.exp(1j * (psi[path.frames] - want)))).max() < 0.02
    free = sample_plan(model, sched, plan, emb, steps=10)[0].numpy()
    xy_free = states_from_features(free.astype(np.float64)).root_pos[:, :2]
    assert np.linalg.norm(xy_free[path.frames] - path.xy, axis=1).max() > 0.2  # the check above can fail


def test_fixed_lower_body_is_kept_and_the_rest_generated():
    model, sched = _random_mdm()
    emb = torch.nn.functional.normalize(torch.randn(1, EMBED_DIM), dim=-1)
    src = np.random.default_rng(0).normal(size=(90, FEATURE_DIM)).astype(np.float32)
    cols = body_columns("lower")
    mask = np.broadcast_to(cols, src.shape).copy()
    c = Constraints(
        fixed=src, fixed_mask=mask, keyframes=[Keyframe(45, np.full(FEATURE_DIM, 0.3), body_columns("upper"))]
    )
    x = sample_plan(
        model, sched, WindowPlan(90, 1, plan_windows([(0, 90)], [0], 60, 20)), emb, steps=5, constraints=[c]
    )
    x = x[0].numpy()
    np.testing.assert_allclose(x[:, cols], src[:, cols], atol=1e-5)
    up = JOINT_POS.start + 10
    assert abs(x[45, up] - 0.3) < 1e-4 and np.abs(x[:, ~cols] - src[:, ~cols]).max() > 0.1
    with pytest.raises(InputError, match="fixed lower body"):
        c2 = Constraints(fixed=src, fixed_mask=mask, root_path=RootPath(np.array([30]), np.array([[1.0, 0.0]])))
        sample_plan(model, sched, WindowPlan(90, 1, plan_windows([(0, 90)], [0], 60, 20)), emb, constraints=[c2])


# ---------------------------------------------------------------------------------------------- CLI
def _tiny_checkpoint(tmp_path) -> tuple[str, str]:
    rng = np.random.default_rng(0)
    clips = []
    for k, cap in enumerate(TEXTS):
        t = np.arange(60) / 30.0
        f = np.zeros((60, FEATURE_DIM), np.float32)
        f[:, 0] = 0.45
        f[:, 1] = 0.3 * k
        q = 0.3 * np.sin(2 * np.pi * (0.5 + 0.25 * k) * t[:, None] + rng.uniform(0, 6, 20))
        f[:, JOINT_POS], f[:, JOINT_VEL] = q, np.gradient(q, 1 / 30.0, axis=0)
        clips.append(TrainClip(f, [cap]))
    cache = EmbeddingCache(tmp_path / "texts.npz")
    v = rng.normal(size=(len(TEXTS), EMBED_DIM)).astype(np.float32)
    cache.put(TEXTS, v / np.linalg.norm(v, axis=1, keepdims=True))
    cache.save()
    cfg = TrainMDMConfig(
        out=str(tmp_path / "mdm.pt"), text_cache=str(tmp_path / "texts.npz"), allow_encoder=False, minutes=None,
        max_steps=3, batch_size=4, lr=1e-3, model=TINY, diffusion=SchedulerConfig(num_train_timesteps=10),
    )  # fmt: skip
    train_mdm(cfg, clips=clips)
    return cfg.out, cfg.text_cache


def test_cli_generate_timeline_with_constraints(tmp_path, capsys):
    ckpt, cache = _tiny_checkpoint(tmp_path)
    (tmp_path / "pose.json").write_text(json.dumps({"joints": [0.2] * 20}))
    out = tmp_path / "gen"
    base = ["generate", "--checkpoint", ckpt, "--text-cache", cache, "--no-encoder", "--out", str(out)]
    code = cli.main(
        base + ["--timeline", f"0-2: {TEXTS[0]}; 2-3.5: {TEXTS[1]}; 3.5-5: {TEXTS[2]}", "--keyframe",
                f"1.0={tmp_path / 'pose.json'}", "--root-path", "2:0.5,0; 4.5:1.0,0.5", "--steps", "5"]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    files = sorted(out.glob("*.npz"))
    assert len(files) == 1
    m = Motion.load(files[0])
    assert m.n_frames == 150 and m.texts == TEXTS
    assert [s["end_s"] for s in m.meta["timeline"]] == [2.0, 3.5, 5.0]
    assert np.degrees(np.sqrt(np.mean((m.features[30, JOINT_POS] - 0.2) ** 2))) < 2.0
    xy = m.states().root_pos[:, :2]
    assert np.linalg.norm(xy[[60, 135]] - [[0.5, 0.0], [1.0, 0.5]], axis=1).max() < 0.05
    # The exports take a timeline's motion like any other.
    assert cli.main(["export-csv", "--motion", str(files[0]), "--out", str(tmp_path / "tl.csv")]) == 0
    assert cli.main(["export-usd", "--motion", str(files[0]), "--out", str(tmp_path / "tl.usda")]) == 0
    assert (tmp_path / "tl.csv").stat().st_size > 0 and "endTimeCode = 149" in (tmp_path / "tl.usda").read_text()
    # A fixed upper body from that motion, a longer single prompt.
    code = cli.main(
        base[:-1] + [str(tmp_path / "gen2"), "--prompt", TEXTS[1], "--seconds", "4", "--keep-body", "upper",
                     "--body-from", str(files[0]), "--steps", "3"]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    m2 = Motion.load(next((tmp_path / "gen2").glob("*.npz")))
    cols = body_columns("upper")
    assert m2.n_frames == 120
    np.testing.assert_allclose(m2.features[:, cols], m.features[:120, cols], atol=1e-5)
    capsys.readouterr()
    for args, msg in [
        (["--timeline", "0-2: wave; 3-4: walk"], "previous one ends"),
        (["--prompt", TEXTS[0], "--keep-body", "upper"], "go together"),
        (["--prompt", TEXTS[0], "--root-path", "9:1,0", "--seconds", "2"], "outside"),
        ([], "give --prompt"),
    ]:
        assert cli.main(base + args) == 2
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1


def test_caption_follows_the_timeline():
    from robotmdm.render.video import Caption

    tl = [{"start_s": 0.0, "end_s": 2.0, "text": "walk"}, {"start_s": 2.0, "end_s": 3.0, "text": "wave"}]
    m = Motion(features=np.zeros((90, FEATURE_DIM), np.float32), texts=["walk", "wave"], meta={"timeline": tl})
    cap = Caption.from_motion(m)
    assert '"walk"' in cap.text(1.9) and '"wave"' in cap.text(2.0) and '"wave"' in cap.text(3.0)
    assert Caption.from_motion(Motion(features=m.features, texts=["sit"])).text(2.5).startswith('"sit"')


def test_cli_transition_default_is_the_library_default():
    import cli
    from robotmdm.learn.diffusion.timeline import DEFAULT_TRANSITION_S, ComposeConfig

    args = cli.build_parser().parse_args(["generate", "--prompt", "a person waves", "--out", "x"])
    assert args.transition == DEFAULT_TRANSITION_S == ComposeConfig().transition_s
