// The hierarchy around the physics, ported from the library's JAX code (no DOM, no MuJoCo:
// node imports it too). Every number comes from web/gen/controllers.json, which
// ballbeam_mjx/experiments/web.py writes from the library; tests/test_web.py holds each function
// here to its JAX original on states recorded from a C-engine rollout (1e-5).
//
//   geoControl  control/geometric.py control      (the 180 Hz SE(3) controller)
//   geoInit     control/geometric.py init_state   (hover, integrator preloaded)
//   pidAct      control/pid.py increment          (incremental PID, state [e1, e2])
//   policyAct   export.py numpy_policy            (the RL policy's deterministic action)
//   decide      sim2sim host_fns decide           (action, clip to a_max, command law)
//   observe     env.py _step_with                 (observation vector, termination)

export const OBS_NAMES = ["e", "de", "dde", "v_b", "theta", "omega", "v_rz", "a_prev"];

/** The config's observation order must be the one observe() builds. */
export function checkConfig(cfg) {
  if (cfg.task.obs_names.join() !== OBS_NAMES.join()) {
    throw new Error(`observation order ${cfg.task.obs_names} is not the port's ${OBS_NAMES}`);
  }
  return cfg;
}

const clip = (x, lo, hi) => Math.min(Math.max(x, lo), hi);
const norm = (v) => Math.hypot(...v);
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
  a[0] * b[1] - a[1] * b[0]];
const dot = (a, b) => a.reduce((s, x, i) => s + x * b[i], 0);
const matT = (m) => [0, 1, 2].map((i) => [0, 1, 2].map((j) => m[j][i]));
const matMul = (a, b) => a.map((row) => [0, 1, 2].map((j) => dot(row, [b[0][j], b[1][j], b[2][j]])));

/** Rope tension of a level beam with the ball at rest at p_b (model.py static_rope_tension). */
export function staticRopeTension(task, p_b) {
  const L = task.beam_length;
  return task.gravity * (task.beam_mass * L / 2 + task.ball_mass * p_b) / L;
}

/** Hover in equilibrium under an extra load: {int_vz, rotor_speed}. */
export function geoInit(p, load) {
  const speed = Math.sqrt((p.mass * p.gravity + load) / 4 / p.thrust_coeff);
  return { int_vz: -load / (p.mass * p.ki_z), rotor_speed: [speed, speed, speed, speed] };
}

/** Lee's law: collective thrust, body moments, new integral. rot: 3x3 rows (body to world). */
function desiredWrench(p, s, pos, vel, rot, omega, refXY, vRef) {
  const evz = vel[2] - vRef;
  const intVz = clip(s.int_vz + evz * p.dt, -p.int_limit, p.int_limit);
  let acc = [0, 1].map((i) => -p.kx_xy * (pos[i] - refXY[i]) - p.kv_xy * vel[i]);
  const accZ = -p.kv_z * evz - p.ki_z * intVz;
  const tiltCap = Math.tan(p.max_tilt) * (p.gravity + accZ);
  const scale = Math.min(1, Math.max(tiltCap, 0) / (norm(acc) + 1e-9));
  acc = acc.map((a) => a * scale);
  const force = [p.mass * acc[0], p.mass * acc[1], p.mass * (p.gravity + accZ)];
  const thrust = dot(force, [rot[0][2], rot[1][2], rot[2][2]]);
  const fn = norm(force) + 1e-9;
  const b3d = force.map((f) => f / fn);
  let b2d = cross(b3d, [1, 0, 0]);  // yaw hold at 0
  const bn = norm(b2d) + 1e-9;
  b2d = b2d.map((b) => b / bn);
  const b1d = cross(b2d, b3d);
  const rotD = [0, 1, 2].map((i) => [b1d[i], b2d[i], b3d[i]]);
  const a = matMul(matT(rotD), rot), b = matMul(matT(rot), rotD);
  const eRot = [0.5 * (a[2][1] - b[2][1]), 0.5 * (a[0][2] - b[0][2]), 0.5 * (a[1][0] - b[1][0])];
  const jw = [0, 1, 2].map((i) => p.inertia[i] * omega[i]);
  const gyro = cross(omega, jw);
  const moment = [0, 1, 2].map((i) => -p.k_att[i] * eRot[i] - p.k_rate[i] * omega[i] + gyro[i]);
  return { thrust, moment, intVz };
}

/** One 180 Hz step: {thrusts (4), s: new {int_vz, rotor_speed}}. */
export function geoControl(p, s, pos, vel, rot, omega, refXY, vRef) {
  const { thrust, moment, intVz } = desiredWrench(p, s, pos, vel, rot, omega, refXY, vRef);
  const wrench = [thrust, ...moment];
  const speed = p.alloc_inv.map((row, k) => {
    const f = clip(dot(row, wrench), 0, p.max_thrust);
    const wCmd = Math.sqrt(f / p.thrust_coeff), w = s.rotor_speed[k];
    const tau = wCmd > w ? p.tau_up : p.tau_down;
    return w + (wCmd - w) * (1 - Math.exp(-p.dt / tau));
  });
  return { thrusts: speed.map((w) => p.thrust_coeff * w * w),
           s: { int_vz: intVz, rotor_speed: speed } };
}

/** Incremental PID: a = Kp e' + Kp dt/Ti e + Kp Td/dt e''; state [e_{k-1}, e_{k-2}]. */
export function pidAct(g, dt, state, fullObs, idxE) {
  const e = fullObs[idxE], [e1, e2] = state;
  const a = g.kp * (e - e1) + g.kp * dt / g.ti * e + g.kp * g.td / dt * (e - 2 * e1 + e2);
  return { a, state: [e, e1] };
}

/** A float32 array of controllers.json ({shape, float32_base64}) as a Float64Array. */
function unpack(x) {
  const bytes = Uint8Array.from(atob(x.float32_base64), (c) => c.charCodeAt(0));
  return Float64Array.from(new Float32Array(bytes.buffer));
}

/** The policy's layers as flat row-major Float64Arrays (kernel [in, out]): a plain loop over
 * them is what keeps one decision well under the 16 ms of a 60 Hz step in the browser. */
export function flatPolicy(p) {
  const layers = [];
  for (let l = 0; l < p.num_layers; l++) {
    const W = p[`kernel_${l}`];
    layers.push({ n: W.shape[0], m: W.shape[1], W: unpack(W), b: unpack(p[`bias_${l}`]) });
  }
  return { ...p, layers };
}

/** The RL policy's deterministic action a_max tanh(mean) from the whole observation
 * (``p`` from flatPolicy). */
export function policyAct(p, fullObs) {
  let x = Float64Array.from(p.obs_indices,
    (i, k) => (fullObs[i] * p.obs_mask[i] - p.obs_mean[k]) / p.obs_std[k]);
  p.layers.forEach(({ n, m, W, b }, l) => {
    const z = Float64Array.from(b);
    for (let i = 0; i < n; i++) {
      const xi = x[i];
      for (let j = 0; j < m; j++) z[j] += xi * W[i * m + j];
    }
    if (l < p.layers.length - 1) for (let j = 0; j < m; j++) z[j] /= 1 + Math.exp(-z[j]);  // swish
    x = z;
  });
  return p.a_max * Math.tanh(x[0]);
}

/** A controller of the page: {name, init(fullObs) -> state, act(state, fullObs) -> {a, state},
 * retarget(state, shift) -> state, vMax}. */
export function makeController(cfg, name, cap) {
  const idxE = OBS_NAMES.indexOf("e");
  if (name === "rl") {
    const policy = flatPolicy(cfg.rl.policy);
    return { name, vMax: cfg.rl.v_max, init: () => [], retarget: (s) => s,
             act: (s, obs) => ({ a: policyAct(policy, obs), state: s }) };
  }
  const gains = cfg.pid.caps[String(cap ?? cfg.pid.default_cap)];
  if (!gains) throw new Error(`no PID gains for v_max ${cap}`);
  const dt = 1 / cfg.task.high_level_hz;
  return { name, vMax: Number(cap ?? cfg.pid.default_cap),
           init: (obs) => [obs[idxE], obs[idxE]],
           retarget: (s, shift) => s.map((e) => e + shift),
           act: (s, obs) => pidAct(gains, dt, s, obs, idxE) };
}

/** The 60 Hz decision: the increment clipped to +-a_max, v_rz = clip(v_rz + a, +-v_max). */
export function decide(task, ctrl, cstate, fullObs, vCmd, vMax) {
  const out = ctrl.act(cstate, fullObs);
  const a = clip(out.a, -task.a_max, task.a_max);
  return { a, vCmd: clip(vCmd + a, -vMax, vMax), cstate: out.state };
}

/** Observation [e, e', e'', v_b, theta, omega, v_rz, a_prev] and termination after a step. */
export function observe(task, meas, e1, e2, p_g, a, vCmd) {
  const [p_b, v_b, theta, omega] = meas;
  const e = p_b - p_g;
  const fullObs = [e, e - e1, e - 2 * e1 + e2, v_b, theta, omega, vCmd, a];
  const done = Math.abs(theta) > task.theta_max || p_b < 0 || p_b > task.beam_length;
  return { fullObs, done };
}
