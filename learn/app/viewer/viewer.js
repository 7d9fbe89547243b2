// RobotMDM viewer: draws the generated motion and its simulated tracking side by side (three.js).
// The server sends world body frames per frame (positions, quaternions w x y z; z up), so the page
// needs no kinematics: each body is a Group, each collision shape a mesh inside it.
import * as THREE from "/vendor/three.module.min.js";

const $ = (id) => document.getElementById(id);
const SIDE_OFFSET = 0.9; // [m] the simulated robot stands this far to the reference's left (+y): on
// screen to its right, seen from the default camera in front of the robots (+x)
const state = { frame: 0, playing: false, framesDrawn: 0, clickAt: null, firstMotionMs: null, tracked: false };
window.viewerState = state; // read by the browser test

const view = $("view");
const renderer = new THREE.WebGLRenderer({ antialias: true });
renderer.setPixelRatio(window.devicePixelRatio);
view.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x2b3038);
const camera = new THREE.PerspectiveCamera(40, 1, 0.05, 100);
camera.up.set(0, 0, 1);
scene.add(new THREE.HemisphereLight(0xffffff, 0x404040, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.8);
sun.position.set(2, 1.5, 4);
scene.add(sun);
const grid = new THREE.GridHelper(20, 40, 0x707780, 0x4a5059);
grid.rotation.x = Math.PI / 2; // GridHelper lies in x-z; our ground is x-y
scene.add(grid);

// Orbit camera about a target: drag = azimuth / elevation, wheel = distance.
const orbit = { az: -0.35, el: 0.28, dist: 3.2, target: new THREE.Vector3(0, SIDE_OFFSET / 2, 0.45) };
function placeCamera() {
  const c = Math.cos(orbit.el);
  camera.position.set(
    orbit.target.x + orbit.dist * c * Math.cos(orbit.az),
    orbit.target.y + orbit.dist * c * Math.sin(orbit.az),
    orbit.target.z + orbit.dist * Math.sin(orbit.el));
  camera.lookAt(orbit.target);
}
let drag = null;
renderer.domElement.addEventListener("pointerdown", (e) => (drag = [e.clientX, e.clientY]));
window.addEventListener("pointerup", () => (drag = null));
window.addEventListener("pointermove", (e) => {
  if (!drag) return;
  orbit.az -= (e.clientX - drag[0]) * 0.008;
  orbit.el = Math.min(1.4, Math.max(-0.1, orbit.el + (e.clientY - drag[1]) * 0.008));
  drag = [e.clientX, e.clientY];
});
renderer.domElement.addEventListener("wheel", (e) => {
  orbit.dist = Math.min(12, Math.max(0.8, orbit.dist * Math.exp(e.deltaY * 0.001)));
  e.preventDefault();
}, { passive: false });

function resize() {
  const w = view.clientWidth, h = view.clientHeight;
  renderer.setSize(w, h, false);
  camera.aspect = w / Math.max(h, 1);
  camera.updateProjectionMatrix();
}
window.addEventListener("resize", resize);

function quat(wxyz) { return new THREE.Quaternion(wxyz[1], wxyz[2], wxyz[3], wxyz[0]); }

function makeRobot(robot, tint) {
  const bodies = robot.bodies.map(() => new THREE.Group());
  for (const s of robot.shapes) {
    let geom;
    if (s.type === "sphere") geom = new THREE.SphereGeometry(s.size[0], 16, 12);
    else if (s.type === "capsule") {
      geom = new THREE.CapsuleGeometry(s.size[0], 2 * s.size[1], 6, 14);
      geom.rotateX(Math.PI / 2); // three's capsule runs along y, MuJoCo's along z
    } else geom = new THREE.BoxGeometry(2 * s.size[0], 2 * s.size[1], 2 * s.size[2]);
    const color = new THREE.Color(s.rgba[0], s.rgba[1], s.rgba[2]).lerp(new THREE.Color(tint), 0.25);
    const mesh = new THREE.Mesh(geom, new THREE.MeshStandardMaterial({ color, roughness: 0.6 }));
    mesh.position.set(...s.pos);
    mesh.quaternion.copy(quat(s.quat));
    bodies[s.body].add(mesh);
  }
  const root = new THREE.Group();
  bodies.forEach((b) => root.add(b));
  root.visible = false;
  scene.add(root);
  return { root, bodies, motion: null };
}

function pose(r, f, dy) {
  const m = r.motion;
  if (!m) return;
  const k = Math.min(f, m.frames - 1);
  r.bodies.forEach((b, i) => {
    const p = m.body_pos[k][i];
    b.position.set(p[0], p[1] + dy, p[2]);
    b.quaternion.copy(quat(m.body_quat[k][i]));
  });
  r.root.visible = true;
}

let ref = null, sim = null, clock = 0, last = performance.now();
function loop(now) {
  const dt = (now - last) / 1000;
  last = now;
  if (state.playing && ref.motion) {
    clock += dt;
    const n = ref.motion.frames;
    const f = Math.floor(clock * ref.motion.fps) % (n + 15); // hold the last frame for 0.5 s
    state.frame = Math.min(f, n - 1);
    pose(ref, state.frame, 0);
    pose(sim, state.frame, SIDE_OFFSET);
    // Follow the reference's root (body 0) in the ground plane.
    const p = ref.motion.body_pos[state.frame][0];
    orbit.target.set(p[0], p[1] + SIDE_OFFSET / 2, 0.45);
  }
  placeCamera();
  renderer.render(scene, camera);
  if (state.playing && state.firstMotionMs === null && state.clickAt !== null) {
    state.firstMotionMs = performance.now() - state.clickAt;
  }
  state.framesDrawn += 1;
  requestAnimationFrame(loop);
}

const fmt = (x, d = 3) => (x === null || x === undefined ? "-" : Number(x).toFixed(d));

async function post(path, body) {
  const r = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
  const out = await r.json();
  if (!r.ok) throw new Error(out.error || r.statusText);
  return out;
}

async function generate() {
  const button = $("generate");
  button.disabled = true;
  state.clickAt = performance.now();
  state.firstMotionMs = null;
  state.tracked = false;
  sim.root.visible = false;
  sim.motion = null;
  for (const id of ["realism", "fell", "timing"]) $(id).textContent = "-";
  document.querySelectorAll("[id^=err_]").forEach((e) => (e.textContent = "-"));
  try {
    $("status").textContent = "generating...";
    const g = await post("/api/generate", {
      prompt: $("prompt").value, model: $("model").value,
      seconds: parseFloat($("seconds").value), seed: parseInt($("seed").value, 10),
    });
    ref.motion = g;
    clock = 0;
    state.playing = true;
    $("realism").textContent = fmt(g.realism);
    $("status").textContent = `${g.model}: ${g.frames} frames; tracking in simulation...`;
    const t = await post("/api/track", { id: g.id });
    sim.motion = t;
    state.tracked = true;
    $("fell").textContent = t.fell ? `yes, at ${fmt(t.fall_time_s, 2)} s` : "no";
    for (const [k, v] of Object.entries(t.errors)) if ($("err_" + k)) $("err_" + k).textContent = fmt(v);
    $("timing").textContent = `${fmt(g.timing_s.generate, 1)} / ${fmt(t.timing_s.track, 1)}`;
    $("status").textContent = `${g.model}: "${g.prompt}"`;
  } catch (err) {
    $("status").textContent = "error: " + err.message;
  } finally {
    button.disabled = false;
  }
}

async function main() {
  resize();
  const robot = await (await fetch("/api/robot")).json();
  ref = makeRobot(robot, 0x4f8cff);
  sim = makeRobot(robot, 0xff9a3c);
  $("seconds").value = robot.seconds;
  $("seconds").max = robot.max_seconds;
  $("generate").addEventListener("click", generate);
  state.ready = true;
  requestAnimationFrame(loop);
}
main();
