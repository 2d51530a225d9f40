// teledex-rt browser client: any phone's browser as the TeleDex app. Served by teledex-rt itself
// (no CDN, no build step). Sends exactly the app's frames: {"rotation": 3 columns, "position": [x, y, z],
// "toggle", "button", "button_secondary"}.
"use strict";

// ---- pose maths (row-major 3x3) ------------------------------------------------------------------
// The app re-axes ARKit's camera transform with M (ARKitManager.swift: simd columns (0,-1,0),
// (0,0,1), (-1,0,0)) and sends M (T(t) T(0)^-1) M^T: the motion since its calibration pose, in the
// world frame. WebXR's 'local' space and ARKit's world are both y up, -z the initial heading, and a
// fixed rotation between the two cameras' axes cancels in T(t) T(0)^-1, so the same formula on the
// WebXR viewer pose gives the app's numbers.
const M = [[0, 0, -1], [-1, 0, 0], [0, 1, 0]];

function matmul(A, B) {
  const C = [[0, 0, 0], [0, 0, 0], [0, 0, 0]];
  for (let i = 0; i < 3; i++) for (let j = 0; j < 3; j++) for (let k = 0; k < 3; k++) C[i][j] += A[i][k] * B[k][j];
  return C;
}
function transpose(A) { return [0, 1, 2].map((i) => [0, 1, 2].map((j) => A[j][i])); }
function apply(A, v) { return [0, 1, 2].map((i) => A[i][0] * v[0] + A[i][1] * v[1] + A[i][2] * v[2]); }

// {R, p}: pose in the world (y up) [m]; returns the app's frame fields
function appPose(cur, start) {
  const Rd = matmul(cur.R, transpose(start.R));
  const q = apply(Rd, start.p);
  const pd = [cur.p[0] - q[0], cur.p[1] - q[1], cur.p[2] - q[2]];
  const R = matmul(matmul(M, Rd), transpose(M));
  return { rotation: transpose(R), position: apply(M, pd) };  // rotation as the app sends it: columns
}

// XRRigidTransform.matrix: column-major 4x4
function poseFromMatrix(m) {
  const R = [0, 1, 2].map((i) => [0, 1, 2].map((j) => m[j * 4 + i]));
  return { R, p: [m[12], m[13], m[14]] };
}

// DeviceOrientation (degrees; W3C: R = Rz(alpha) Rx(beta) Ry(gamma), device axes in east-north-up)
// -> the same y-up world as WebXR (x east, y up, z south); the device axes are the viewer's (x right,
// y up the screen, z out of the screen). Position: held at 0.
function poseFromOrientation(alpha, beta, gamma) {
  const d = Math.PI / 180, a = alpha * d, b = beta * d, g = gamma * d;
  const Rz = [[Math.cos(a), -Math.sin(a), 0], [Math.sin(a), Math.cos(a), 0], [0, 0, 1]];
  const Rx = [[1, 0, 0], [0, Math.cos(b), -Math.sin(b)], [0, Math.sin(b), Math.cos(b)]];
  const Ry = [[Math.cos(g), 0, Math.sin(g)], [0, 1, 0], [-Math.sin(g), 0, Math.cos(g)]];
  const Q = [[1, 0, 0], [0, 0, 1], [0, -1, 0]];
  return { R: matmul(Q, matmul(Rz, matmul(Rx, Ry))), p: [0, 0, 0] };
}

// ---- state -----------------------------------------------------------------------------------------
const ui = {};
const state = { button: false, toggle: false, secondary: false, start: null, latest: null, mode: "", ws: null,
                sent: 0, paired: false };

window.teledex = { appPose, poseFromMatrix, poseFromOrientation, matmul, M,
                   hasPose: () => state.start !== null, mode: () => state.mode };
const token = new URLSearchParams(location.hash.slice(1)).get("t");

function show(id, text, cls) {
  const el = ui[id];
  el.textContent = text;
  if (cls !== undefined) el.className = cls;
}

// ---- the link ----------------------------------------------------------------------------------------
function connect() {
  const session = sessionStorage.getItem("teledex-session");
  if (!session && !token) {
    show("link", "not paired: scan the QR code that teledex-rt shows", "bad");
    return;
  }
  const q = session ? `session=${encodeURIComponent(session)}` : `token=${encodeURIComponent(token)}`;
  const ws = new WebSocket(`wss://${location.host}/ws?${q}`);
  let opened = false;
  state.ws = ws;
  show("link", "connecting...", "wait");
  ws.onopen = () => { opened = true; state.paired = true; show("link", "connected", "ok"); };
  ws.onmessage = (ev) => {
    let m;
    try { m = JSON.parse(ev.data); } catch (e) { return; }
    if (typeof m.session === "string") sessionStorage.setItem("teledex-session", m.session);
    if (m.vibrate && navigator.vibrate) navigator.vibrate(Math.max(1, Math.round(1000 * (m.duration || 0.1))));
    if (typeof m.state === "string") {
      show("robot", m.state + (m.reason ? `: ${m.reason}` : ""), m.state === "tracking" ? "ok" : (m.state === "hold" ? "bad" : "wait"));
    }
  };
  ws.onclose = () => {
    state.ws = null;
    if (!opened) {
      const paired = sessionStorage.getItem("teledex-session");
      show("link", paired ? "server unreachable: retrying" : "refused: scan the QR code again (a token works once)", "bad");
    } else {
      show("link", "disconnected: reconnecting", "bad");
    }
    show("robot", "-", "wait");
    setTimeout(connect, opened ? 500 : 1000);
  };
}

function frame() {
  const f = { rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], position: [0, 0, 0],
              toggle: state.toggle, button: state.button, button_secondary: state.secondary };
  if (state.latest) {
    if (!state.start) state.start = state.latest;
    const p = appPose(state.latest, state.start);
    f.rotation = p.rotation;
    f.position = p.position;
  }
  return f;
}

function send() {
  const ws = state.ws;
  if (!ws || ws.readyState !== WebSocket.OPEN || ws.bufferedAmount > 0) return;  // like the app: skip while one is in flight
  ws.send(JSON.stringify(frame()));
  state.sent++;
}

// ---- pose sources ---------------------------------------------------------------------------------
async function startAR() {
  const session = await navigator.xr.requestSession("immersive-ar", {
    requiredFeatures: ["local"], optionalFeatures: ["dom-overlay"], domOverlay: { root: ui.overlay } });
  const space = await session.requestReferenceSpace("local");
  state.mode = "ar";
  show("mode", "6-DoF: WebXR AR tracking", "ok");
  const onFrame = (t, xrFrame) => {
    const pose = xrFrame.getViewerPose(space);
    if (pose && !pose.emulatedPosition) state.latest = poseFromMatrix(pose.transform.matrix);
    send();
    session.requestAnimationFrame(onFrame);
  };
  session.requestAnimationFrame(onFrame);
  session.addEventListener("end", () => { state.mode = ""; show("mode", "AR session ended: press Start", "bad"); });
}

async function startOrientation() {
  if (typeof DeviceOrientationEvent !== "undefined" && typeof DeviceOrientationEvent.requestPermission === "function") {
    await DeviceOrientationEvent.requestPermission();
  }
  state.mode = "orientation";
  show("mode", "ORIENTATION ONLY: the position is held (this browser has no WebXR AR)", "warn");
  window.addEventListener("deviceorientation", (e) => {
    if (e.alpha === null || e.beta === null || e.gamma === null) return;
    state.latest = poseFromOrientation(e.alpha, e.beta, e.gamma);
  });
  setInterval(send, 1000 / 60);
}

async function start() {
  ui.start.disabled = true;
  let ar = false;
  try { ar = !!(navigator.xr && await navigator.xr.isSessionSupported("immersive-ar")); } catch (e) { ar = false; }
  try {
    if (ar) await startAR(); else await startOrientation();
  } catch (e) {
    show("mode", `cannot start tracking: ${e.message || e}`, "bad");
    ui.start.disabled = false;
  }
}

// ---- controls ---------------------------------------------------------------------------------------
function hold(el, key) {
  const set = (v) => (ev) => { ev.preventDefault(); state[key] = v; el.classList.toggle("on", v); send(); };
  el.addEventListener("pointerdown", set(true));
  for (const e of ["pointerup", "pointercancel", "pointerleave"]) el.addEventListener(e, set(false));
  el.addEventListener("contextmenu", (ev) => ev.preventDefault());
}

window.addEventListener("DOMContentLoaded", async () => {
  for (const id of ["link", "robot", "mode", "start", "deadman", "toggle", "secondary", "reset", "overlay"]) {
    ui[id] = document.getElementById(id);
  }
  let ar = false;
  try { ar = !!(navigator.xr && await navigator.xr.isSessionSupported("immersive-ar")); } catch (e) { ar = false; }
  show("mode", ar ? "6-DoF available (WebXR AR): press Start"
                  : "ORIENTATION ONLY on this browser (no WebXR AR): the position will be held. Press Start", ar ? "ok" : "warn");
  ui.start.addEventListener("click", start);
  hold(ui.deadman, "button");
  hold(ui.secondary, "secondary");
  ui.toggle.addEventListener("click", () => { state.toggle = !state.toggle; ui.toggle.classList.toggle("on", state.toggle); send(); });
  ui.reset.addEventListener("click", () => { state.start = state.latest; });
  connect();
});
