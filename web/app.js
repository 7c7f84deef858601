// The page: MuJoCo WebAssembly, the hierarchy of sim.js, a three.js view, the controls and
// the e(t) plot. ?test=rl|pid[&cap=0.5]&p_b=0.2 runs one 10 s episode as fast as it can and
// leaves the outcome in window.webTest (web/test/browser.mjs reads it); &push_at=T&push=DV
// pushes the ball by DV m/s at T s.
import loadMujoco from "@mujoco/mujoco";
import * as THREE from "three";
import { Episode, loadTask } from "./sim.js";
import { drawScene, makeScene } from "./scene.js";

const $ = (id) => document.getElementById(id);
const query = new URLSearchParams(location.search);
const PUSH_M_S = 0.3;  // one key press or button: this much ball velocity along the beam

function choice() {
  const [name, cap] = $("controller").value.split(":");
  return { name, cap: cap === undefined ? undefined : Number(cap) };
}

/** e(t) since the last reset, the last duration_s of it, with the SR and settle bands. */
function plot(canvas, trace, task) {
  const g = canvas.getContext("2d"), W = canvas.width, H = canvas.height, span = task.duration_s;
  const t1 = Math.max(span, trace.length ? trace[trace.length - 1][0] : 0), t0 = t1 - span;
  const yMax = 0.35, X = (t) => 40 + (W - 50) * (t - t0) / span, Y = (e) => H / 2 - (H / 2 - 12) * e / yMax;
  g.clearRect(0, 0, W, H);
  g.fillStyle = "#e7f3e9";
  g.fillRect(40, Y(task.settle_tol), W - 50, Y(-task.settle_tol) - Y(task.settle_tol));
  g.strokeStyle = "#999"; g.beginPath(); g.moveTo(40, Y(0)); g.lineTo(W - 10, Y(0)); g.stroke();
  g.fillStyle = "#333"; g.font = "12px system-ui";
  g.fillText("e (m)", 2, 12);
  for (const e of [-0.3, 0.3]) g.fillText(e.toFixed(1), 8, Y(e) + 4);
  g.fillText(`t = ${t0.toFixed(1)} .. ${t1.toFixed(1)} s; band: settle zone |e| <= ${task.settle_tol * 1e3} mm`, 48, H - 4);
  g.strokeStyle = "#c0392b"; g.lineWidth = 2; g.beginPath();
  trace.filter(([t]) => t >= t0).forEach(([t, e], i) => (i ? g.lineTo(X(t), Y(e)) : g.moveTo(X(t), Y(e))));
  g.stroke(); g.lineWidth = 1;
}

function showStatus(ep, atEnd, cfg) {
  const task = cfg.task, o = ep.fullObs, v = atEnd || ep.verdict();
  $("state").innerHTML = `t = ${ep.t.toFixed(2)} s &nbsp; e = ${(o[0] * 1e3).toFixed(1)} mm
    &nbsp; v_rz = ${o[6].toFixed(3)} m/s<br>theta = ${o[4].toFixed(3)} rad &nbsp; goal p_g =
    ${ep.p_g.toFixed(3)} m${ep.done ? " &nbsp; <b>terminated</b>" : ""}`;
  const when = atEnd ? `at t = ${task.duration_s} s` : `now (t = ${ep.t.toFixed(1)} s)`;
  $("verdict").className = v.success ? "ok" : "bad";
  $("verdict").innerHTML = `<b>Success</b> (SR) = |e| &lt; ${task.success_tol * 1e3} mm at
    t = ${task.duration_s} s, without the beam passing ${task.theta_max} rad or the ball
    leaving it.<br>${when}: |e| = ${(v.absE * 1e3).toFixed(1)} mm, ${v.terminated ?
    "terminated" : "running"}: <b>${v.success ? "success" : "no success"}</b>${
    v.settledSince === null ? "" : `, in the settle zone since ${v.settledSince.toFixed(2)} s`}`;
}

function showTable(cfg, { name, cap }) {
  const rows = cfg.table1.map((r) => {
    const on = r.controller === name && (name === "rl" || r.v_max === cap);
    return `<tr style="${on ? "font-weight:bold" : ""}"><td style="text-align:left">${r.name}</td>
      <td>${r.SR.toFixed(1)}</td><td>${r.SE_mm.toFixed(1)}</td><td>${r.CONT_s.toFixed(2)}</td></tr>`;
  });
  $("table").innerHTML = `Table I (MJX, 1000 episodes):<table><tr><th></th><th>SR %</th>
    <th>SE mm</th><th>CONT s</th></tr>${rows.join("")}</table>`;
}

/** The beam's plane y = 0 under the pointer, as the distance along the beam from the pivot. */
function alongBeam(view, ev, data, beamBody) {
  const r = view.renderer.domElement.getBoundingClientRect();
  const ray = new THREE.Raycaster();
  ray.setFromCamera(new THREE.Vector2((ev.clientX - r.left) / r.width * 2 - 1,
                                      1 - (ev.clientY - r.top) / r.height * 2), view.camera);
  const hit = ray.ray.intersectPlane(new THREE.Plane(new THREE.Vector3(0, 1, 0), 0), new THREE.Vector3());
  if (!hit) return null;
  const x = data.xpos.subarray(3 * beamBody), R = data.xmat.subarray(9 * beamBody);
  return (hit.x - x[0]) * R[0] + (hit.y - x[1]) * R[3] + (hit.z - x[2]) * R[6];
}

function wire(app) {
  const { ep, cfg, view } = app, L = cfg.task.beam_length;
  app.goal = cfg.task.p_g;
  const reset = () => {
    const c = choice();
    ep.reset(cfg.start.p_b, app.goal, c.name, c.cap);  // the goal stays where it was put
    app.trace = [[0, ep.e]];
    app.atEnd = null;
    showTable(cfg, c);
  };
  $("controller").onchange = reset;
  $("reset").onclick = reset;
  app.pushed = 0;  // the sum of every push, m/s
  const push = (dv) => { ep.push(dv); app.pushed += dv; };
  $("pushl").onclick = () => push(-PUSH_M_S);
  $("pushr").onclick = () => push(PUSH_M_S);
  addEventListener("keydown", (e) => {
    if (e.key === "ArrowLeft") push(-PUSH_M_S);
    if (e.key === "ArrowRight") push(PUSH_M_S);
    if (e.key === "r") reset();
  });
  const canvas = view.renderer.domElement;
  let drag = null;
  canvas.onpointerdown = (ev) => {
    const s = alongBeam(view, ev, ep.data, app.beamBody);
    const ball = ep.data.qpos[cfg.task.indices.ball_qpos];
    drag = s !== null && Math.abs(s - ball) < 0.05 ? { s, t: performance.now() } : null;
  };
  canvas.onpointerup = (ev) => {
    const s = alongBeam(view, ev, ep.data, app.beamBody);
    if (s === null) return;
    if (drag) {  // a flick: the drag's speed along the beam, within +-1 m/s
      const dt = Math.max(0.05, (performance.now() - drag.t) / 1000);
      push(Math.max(-1, Math.min(1, (s - drag.s) / dt)));
    } else {
      app.goal = Math.min(0.95 * L, Math.max(0.05 * L, s));
      ep.setGoal(app.goal);
    }
    drag = null;
  };
  reset();
}

function loop(app) {
  const { ep, cfg } = app, dt = 1 / cfg.task.high_level_hz;
  let last = performance.now(), acc = 0;
  const frame = (now) => {
    acc += Math.min(0.1, (now - last) / 1000);  // real time; at most 0.1 s caught up per frame
    last = now;
    for (; acc >= dt; acc -= dt) {
      ep.step();
      app.trace.push([ep.t, ep.e]);
      if (!app.atEnd && ep.t >= cfg.task.duration_s - 1e-9) app.atEnd = ep.verdict();
    }
    drawScene(app.view, ep.model, ep.data, app.beamBody, ep.p_g);
    plot($("plot"), app.trace, cfg.task);
    showStatus(ep, app.atEnd, cfg);
    requestAnimationFrame(frame);
  };
  requestAnimationFrame(frame);
}

/** One episode from the query's start, as fast as it runs: the browser test's measurement. */
function runTest(app, name, loaded) {
  const { ep, cfg } = app;
  const cap = query.has("cap") ? Number(query.get("cap")) : undefined;
  ep.reset(Math.fround(Number(query.get("p_b") ?? cfg.start.p_b)), cfg.task.p_g, name, cap);
  const n = Math.round(cfg.task.duration_s * cfg.task.high_level_hz), t0 = performance.now();
  app.trace = [[0, ep.e]];
  const pushAt = query.has("push_at") ? Math.round(Number(query.get("push_at")) * cfg.task.high_level_hz) : -1;
  for (let k = 0; k < n; k++) {
    if (k === pushAt) ep.push(Number(query.get("push")));
    ep.step();
    app.trace.push([ep.t, ep.e]);
  }
  const simMs = performance.now() - t0;
  $("controller").value = name === "rl" ? "rl" : `pid:${ep.ctrl.vMax}`;
  showTable(cfg, { name, cap: ep.ctrl.vMax });
  drawScene(app.view, ep.model, ep.data, app.beamBody, ep.p_g);
  plot($("plot"), app.trace, cfg.task);
  showStatus(ep, ep.verdict(), cfg);
  const resources = performance.getEntriesByType("resource").map((r) => ({
    name: new URL(r.name).pathname, bytes: r.encodedBodySize, ms: r.duration }));
  window.webTest = { controller: name, v_max: ep.ctrl.vMax, final_e: ep.e, done: ep.done,
                     verdict: ep.verdict(), e: app.trace.map(([, e]) => e), decisions: n,
                     sim_ms: simMs, load_ms: loaded, resources };
}

async function main() {
  const t0 = performance.now();
  const mujoco = await loadMujoco();
  const tWasm = performance.now();
  const { model, cfg } = await loadTask(mujoco, new URL("../", location.href));
  const tModel = performance.now();
  const ep = new Episode(mujoco, model, cfg);
  const beamJoint = [...model.jnt_qposadr].indexOf(cfg.task.indices.beam_qpos);
  const app = { ep, cfg, view: makeScene($("view"), model), beamBody: model.jnt_bodyid[beamJoint] };
  const loaded = { wasm_ms: tWasm - t0, model_and_controllers_ms: tModel - tWasm,
                   page_to_ready_ms: performance.now() };
  $("load").textContent = `MuJoCo ${mujoco.mj_versionString?.() ?? ""} WebAssembly loaded in ` +
    `${loaded.wasm_ms.toFixed(0)} ms; model and controllers in ${loaded.model_and_controllers_ms.toFixed(0)} ms`;
  if (query.has("test")) return runTest(app, query.get("test"), loaded);
  wire(app);
  loop(app);
  window.ballbeam = app;  // for the console, and the browser test's interaction check
}

main().catch((err) => {
  window.webTest = { error: String(err && err.stack || err) };
  document.body.insertAdjacentHTML("afterbegin", `<pre style="color:#b00">${err}</pre>`);
});
