"""``robotmdm serve``: a local web viewer. Prompt -> MDM or RobotMDM motion -> tracked in simulation,
played side by side in 3D in the browser, with Realism and the Table 3 tracking errors.

Stack: Python's own ``http.server`` (no extra dependency) serves a static page
(learn/app/viewer/index.html, viewer.js) and a small JSON API; the page draws with three.js,
vendored as learn/app/viewer/vendor/three.module.min.js (r170, MIT, see LICENSE-three.txt there),
so it works offline. The models are loaded once, at start, from the shipped checkpoints.

API (JSON bodies):

* ``GET /api/robot``: the robot's bodies and collision shapes (type, size, body, local frame, colour).
* ``POST /api/generate`` ``{"prompt", "model": "MDM" | "RobotMDM", "seconds", "seed", "candidates"}``:
  samples the motion and returns ``{"id", "fps", "frames", "body_pos" (n, B, 3), "body_quat" (n, B, 4)
  (w, x, y, z), "realism", "timing_s"}``; the page starts playing it at once.
* ``POST /api/track`` ``{"id"}``: tracks that motion with the policy in our simulator and returns the
  simulated body frames, ``errors`` (the five Table 3 columns), ``fell``, ``fall_time_s``,
  ``mean_reward``; the page adds the simulated robot beside the reference.

Generation and tracking are two calls so that the first motion is on screen before tracking ends.

Seam for candidates / verification (best-of-N under the simulator, another work item): the
``candidates`` field is parsed and passed to :meth:`Viewer.generate`; values above 1 are refused
with a clear message until a ``choose`` hook is given (``Viewer(..., choose=fn)``, ``fn(motions) ->
index``), which is where a verify-by-tracking selection plugs in.
"""

from __future__ import annotations

import json
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np

from robotmdm.learn.checkpoint import shipped
from robotmdm.robot.errors import InputError

STATIC_DIR = Path(__file__).with_name("viewer")
"""The page, its script and the vendored three.js."""

MODELS = ("MDM", "RobotMDM")
"""Model names the page offers."""

CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8", ".txt": "text/plain"}


@dataclass
class ServeConfig:
    """``robotmdm serve``."""

    port: int = 8000
    """TCP port (0: any free port)."""
    host: str = "127.0.0.1"
    """Address to listen on (local only by default)."""
    mdm: str = shipped("mdm.pt")
    """MDM checkpoint."""
    robotmdm: str = shipped("robotmdm.pt")
    """RobotMDM checkpoint."""
    policy: str = shipped("policy.pt")
    """Tracking policy checkpoint (or .onnx)."""
    critic: str = shipped("critic.pt")
    """Motion critic (Realism)."""
    text_cache: str = "runs/serve/texts.npz"
    """Embedding cache of the prompts typed into the page (created if missing)."""
    seconds: float = 4.0
    """Default motion length [s] (the page can change it, up to max_seconds)."""
    max_seconds: float = 10.0
    """Longest motion the page may ask for [s]."""
    guidance: float = 2.5
    """Classifier-free guidance scale."""
    steps: int | None = None
    """Sampling steps (None: all of the model's diffusion steps)."""
    device: str = "cpu"
    """Torch / Warp device of generation and tracking."""
    warmup: bool = True
    """Generate and track one short motion at start (loads the encoder, compiles Warp kernels)."""


def _frames(robot, states) -> dict[str, Any]:
    from robotmdm.robot.kinematics import forward_kinematics

    pos, quat = forward_kinematics(robot, states.root_pos, states.root_quat, states.joint_pos)
    return {
        "frames": int(pos.shape[0]),
        "body_pos": np.round(pos, 5).tolist(),
        "body_quat": np.round(quat, 5).tolist(),
    }


class Viewer:
    """The models and the motions generated so far (kept in memory, newest 32)."""

    def __init__(self, config: ServeConfig, choose: Callable[[list], int] | None = None):
        import torch

        from robotmdm.learn.diffusion.text_encoder import TextEmbedder
        from robotmdm.learn.diffusion.train_mdm import load_mdm
        from robotmdm.learn.rl.critic import load_critic
        from robotmdm.learn.rl.onnx_policy import load_any_policy
        from robotmdm.robot.description import load_robot

        self.config = cfg = config
        self.robot = load_robot()
        self.models = {name: load_mdm(path, cfg.device) for name, path in zip(MODELS, (cfg.mdm, cfg.robotmdm))}
        self.policy = load_any_policy(cfg.policy, cfg.device)
        self.critic = load_critic(cfg.critic, cfg.device)
        Path(cfg.text_cache).parent.mkdir(parents=True, exist_ok=True)
        self.embedder = TextEmbedder(cfg.text_cache, allow_encoder=True)
        self.choose = choose
        self.motions: dict[str, Any] = {}
        self.lock = threading.Lock()
        self._torch = torch
        if cfg.warmup:
            m = self.generate("a person stands still", "MDM", 1.0, 0)
            self.track(m["id"])

    def robot_json(self) -> dict[str, Any]:
        r = self.robot
        return {
            "bodies": list(r.body_names),
            "shapes": [
                {
                    "name": r.shape_names[s],
                    "type": {0: "sphere", 1: "capsule", 2: "box"}.get(int(r.shape_type[s]), "box"),
                    "body": int(r.shape_body[s]),
                    "size": [float(x) for x in r.shape_size[s]],
                    "pos": [float(x) for x in r.shape_pos[s]],
                    "quat": [float(x) for x in r.shape_quat[s]],
                    "rgba": [float(x) for x in r.shape_rgba[s]],
                }
                for s in range(r.shape_count)
            ],
            "models": list(MODELS),
            "seconds": self.config.seconds,
            "max_seconds": self.config.max_seconds,
        }

    def generate(self, prompt: str, model: str, seconds: float, seed: int, candidates: int = 1) -> dict[str, Any]:
        """Sample one motion (module docstring); returns its id, body frames and Realism."""
        from robotmdm.learn.diffusion.generate import (
            card_guidance_interval,
            card_project_limits,
            finish_motions,
            sample_motions,
            sampling_generator,
        )
        from robotmdm.learn.rl.critic import realism
        from robotmdm.robot.motion import states_from_features

        prompt = (prompt or "").strip()
        if not prompt:
            raise InputError("prompt: empty")
        if model not in self.models:
            raise InputError(f"model: unknown {model!r}, expected one of {', '.join(MODELS)}")
        if not 0.5 <= seconds <= self.config.max_seconds:
            raise InputError(f"seconds: {seconds} outside [0.5, {self.config.max_seconds}]")
        if candidates > 1 and self.choose is None:
            raise InputError(
                "candidates: best-of-N selection is not available in this build (give Viewer a choose hook)"
            )
        t0 = time.perf_counter()
        mdm, scheduler, card = self.models[model]
        with self.lock, self._torch.no_grad():
            emb = self.embedder.embed([prompt], "prompt")
            text = self._torch.from_numpy(np.repeat(emb, max(candidates, 1), axis=0)).to(self.config.device)
            n = int(round(seconds * mdm.config.fps))
            x = sample_motions(
                mdm, scheduler, text, n, self.config.guidance, sampling_generator(seed, self.config.device),
                self.config.steps, guidance_interval=card_guidance_interval(card, model),
            )  # fmt: skip
            feats = x.cpu().numpy().astype(np.float32)
            # As generate returns them: onto the joint limits where the card says so (feet as sampled).
            finished = finish_motions(list(feats), float(mdm.config.fps), bool(card_project_limits(card, model)), False)
            feats = np.stack([f for f, _ in finished])
            pick = self.choose(list(feats)) if candidates > 1 else 0
            features = feats[pick]
            t_gen = time.perf_counter() - t0
            score = float(realism(self.critic, features))
        fps = float(mdm.config.fps)
        mid = uuid.uuid4().hex[:12]
        self.motions[mid] = {"features": features, "fps": fps, "prompt": prompt, "model": model}
        while len(self.motions) > 32:
            self.motions.pop(next(iter(self.motions)))
        states = states_from_features(features, fps)
        return {
            "id": mid,
            "prompt": prompt,
            "model": model,
            "fps": fps,
            **_frames(self.robot, states),
            "realism": score,
            "timing_s": {"generate": t_gen, "total": time.perf_counter() - t0},
        }

    def track(self, motion_id: str) -> dict[str, Any]:
        """Track a generated motion with the policy in our simulator (nominal robot, from frame 0)."""
        from robotmdm.learn.rl.track import TrackConfig, simulate_tracking

        m = self.motions.get(motion_id)
        if m is None:
            raise InputError(f"id: unknown motion {motion_id!r}")
        t0 = time.perf_counter()
        with self.lock:
            res = simulate_tracking(self.policy, [m["features"]], m["fps"], TrackConfig(device=self.config.device))[0]
        return {
            "id": motion_id,
            "fps": m["fps"],
            **_frames(self.robot, res.states),
            "errors": res.errors,
            "fell": res.fell,
            "fall_time_s": res.fall_time_s,
            "mean_reward": res.mean_reward,
            "timing_s": {"track": time.perf_counter() - t0},
        }


def make_handler(viewer: Viewer):
    """The request handler class bound to ``viewer``."""

    class Handler(BaseHTTPRequestHandler):
        def log_message(self, fmt, *args):  # quiet: one line per API call is printed by serve()
            pass

        def _send(self, status: int, body: bytes, ctype: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def _json(self, status: int, obj: Any) -> None:
            self._send(status, json.dumps(obj).encode(), "application/json")

        def do_GET(self):  # noqa: N802 - http.server's naming
            path = self.path.split("?", 1)[0]
            if path == "/api/robot":
                return self._json(200, viewer.robot_json())
            rel = "index.html" if path in ("/", "/index.html") else path.lstrip("/")
            f = (STATIC_DIR / rel).resolve()
            if STATIC_DIR.resolve() not in f.parents or not f.is_file():
                return self._send(404, b"not found", "text/plain")
            self._send(200, f.read_bytes(), CONTENT_TYPES.get(f.suffix, "application/octet-stream"))

        def do_POST(self):  # noqa: N802
            try:
                n = int(self.headers.get("Content-Length", 0))
                body = json.loads(self.rfile.read(n) or b"{}")
                if self.path == "/api/generate":
                    out = viewer.generate(
                        str(body.get("prompt", "")),
                        str(body.get("model", "RobotMDM")),
                        float(body.get("seconds", viewer.config.seconds)),
                        int(body.get("seed", 0)),
                        int(body.get("candidates", 1)),
                    )
                elif self.path == "/api/track":
                    out = viewer.track(str(body.get("id", "")))
                else:
                    return self._json(404, {"error": f"unknown endpoint {self.path}"})
            except (InputError, ValueError, TypeError) as err:
                return self._json(HTTPStatus.BAD_REQUEST, {"error": str(err)})
            print(f"{self.path}: {json.dumps(out.get('timing_s', {}))}", flush=True)
            self._json(200, out)

    return Handler


def make_server(config: ServeConfig, viewer: Viewer | None = None) -> ThreadingHTTPServer:
    """The HTTP server (not yet serving); ``server.server_address`` has the port actually bound."""
    viewer = viewer or Viewer(config)
    try:
        return ThreadingHTTPServer((config.host, config.port), make_handler(viewer))
    except OSError as err:
        raise InputError(f"--port {config.port}: cannot listen ({err.strerror})") from None


def serve(config: ServeConfig) -> None:
    """Load the models, then serve until Ctrl-C."""
    for flag, path in (("--mdm", config.mdm), ("--robotmdm", config.robotmdm), ("--policy", config.policy)):
        if not Path(path).is_file():
            raise InputError(f"{flag} {path}: checkpoint not found")
    server = make_server(config)
    host, port = server.server_address[:2]
    print(f"robotmdm viewer on http://{host}:{port}/ (Ctrl-C to stop)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
