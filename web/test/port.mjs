// The port held to the JAX hierarchy: every call recorded by ballbeam_mjx/experiments/web.py
// (reference.json, a C-engine rollout per controller) replayed through web/control.js.
// Prints {controller: {function: max |JS - JAX|}} as JSON and fails above TOL.
// Usage: node web/test/port.mjs web/gen/controllers.json web/gen/reference.json
import fs from "node:fs";
import { checkConfig, decide, geoControl, makeController, observe } from "../control.js";

const [cfg, ref] = process.argv.slice(2, 4).map((f) => JSON.parse(fs.readFileSync(f, "utf8")));
checkConfig(cfg);
// The difference relative to the JAX value where it exceeds 1 (rotor speeds are ~1e3 rad/s,
// float32 in JAX), absolute below.
const TOL = 1e-5;
const maxDiff = (a, b) => a.reduce((m, x, i) =>
  Math.max(m, Math.abs(x - b[i]) / Math.max(1, Math.abs(b[i]))), 0);
const rows = (r) => [r.slice(0, 3), r.slice(3, 6), r.slice(6, 9)];

function replay(name, run) {
  const ctrl = makeController(cfg, name, run.v_max);
  const d = { decide: 0, low: 0, observe: 0, init: 0 };
  const st = run.records.start;
  d.init = maxDiff(ctrl.init(st.full_obs), st.cstate);
  for (const r of run.records.decide) {
    const out = decide(cfg.task, ctrl, r.cstate, r.full_obs, r.v_cmd[0], r.v_max[0]);
    d.decide = Math.max(d.decide, maxDiff([out.a, out.vCmd, ...out.cstate],
                                          [r.a[0], r.v_cmd_new[0], ...r.cstate_new]));
  }
  for (const r of run.records.low) {
    const out = geoControl(cfg.geo, { int_vz: r.int_vz[0], rotor_speed: r.rotor_speed },
                           r.pos, r.vel, rows(r.rot), r.omega, cfg.task.tip_xy, r.v_cmd[0]);
    d.low = Math.max(d.low, maxDiff([...out.thrusts, out.s.int_vz, ...out.s.rotor_speed],
                                    [...r.thrusts, r.int_vz_new[0], ...r.rotor_speed_new]));
  }
  for (const r of run.records.observe) {
    const out = observe(cfg.task, r.meas, r.e1[0], r.e2[0], r.p_g[0], r.a[0], r.v_cmd[0]);
    d.observe = Math.max(d.observe, maxDiff(out.fullObs, r.full_obs),
                         out.done === r.done ? 0 : Infinity);
  }
  return { ...d, calls: { decide: run.records.decide.length, low: run.records.low.length,
                          observe: run.records.observe.length } };
}

const out = {};
for (const [name, run] of Object.entries(ref.runs)) out[name] = replay(name, run);
console.log(JSON.stringify(out));
const worst = Math.max(...Object.values(out).flatMap((d) => [d.init, d.decide, d.low, d.observe]));
if (!(worst <= TOL)) {
  console.error(`port: web/control.js differs from the JAX hierarchy by ${worst} > ${TOL}`);
  process.exit(1);
}
console.log("port: web/control.js matches the JAX hierarchy on every recorded call " +
            `(max ${worst.toExponential(1)} <= ${TOL})`);
