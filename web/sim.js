// One episode of the task in MuJoCo WebAssembly: the model of assets/mjcf/ as the library
// builds it, and the hierarchy of web/control.js around mj_step, as the C-engine rollout of
// ballbeam_mjx/experiments/sim2sim.py runs it (no DOM: the page and node both use it).
import { checkConfig, decide, geoControl, geoInit, makeController, observe,
         staticRopeTension } from "./control.js";

/** The MjModel of env.mj_model: the XML compiled, then model.json's fields written in. */
export async function loadTask(mujoco, root) {
  const get = async (path, kind) => {
    const r = await fetch(new URL(path, root));
    if (!r.ok) throw new Error(`cannot fetch ${path}: ${r.status} (run make web)`);
    return kind === "json" ? r.json() : r.text();
  };
  const [patch, cfg] = await Promise.all([get("web/gen/model.json", "json"),
                                          get("web/gen/controllers.json", "json")]);
  const model = mujoco.MjModel.from_xml_string(await get(patch.xml, "text"));
  for (const [name, values] of Object.entries(patch.fields)) {
    if (model[name].length !== values.length) throw new Error(`model field ${name}: size`);
    model[name].set(values);
  }
  const opt = model.opt;
  for (const [name, value] of Object.entries(patch.opt)) opt[name] = value;
  return { model, cfg: checkConfig(cfg) };
}

/** SR's criterion as evaluate.metric_update/metric_finish fold it, sample by sample. */
function metricUpdate(m, k, absE, done, task) {
  const terminated = m.terminated || done;
  const inside = absE <= task.settle_tol && !terminated;
  return { lastOut: inside ? m.lastOut : k, terminated,
           finalAbsE: m.terminated ? m.finalAbsE : absE };
}

export class Episode {
  constructor(mujoco, model, cfg) {
    this.mujoco = mujoco;
    this.model = model;
    this.cfg = cfg;
    this.task = cfg.task;
    this.idx = cfg.task.indices;
    this.data = new mujoco.MjData(model);
  }

  /** The equilibrium start of env.reset_to: ball at rest at p_b, level beam, hover. */
  reset(p_b, p_g, controller = "rl", cap = undefined) {
    const { mujoco, model, data, idx, task } = this;
    this.ctrl = makeController(this.cfg, controller, cap);
    mujoco.mj_resetData(model, data);
    data.qpos[idx.ball_qpos] = p_b;
    this.geo = geoInit(this.cfg.geo, staticRopeTension(task, p_b));
    data.ctrl.set(this.geo.rotor_speed.map((w) => this.cfg.geo.thrust_coeff * w * w));
    mujoco.mj_forward(model, data);
    const e0 = p_b - p_g;
    this.p_g = p_g;
    this.fullObs = [e0, 0, 0, 0, 0, 0, 0, 0];
    this.e1 = e0;
    this.e2 = e0;
    this.vCmd = 0;
    this.k = 0;
    this.done = false;
    this.cstate = this.ctrl.init(this.fullObs);
    this.metric = metricUpdate({ lastOut: 0, terminated: false, finalAbsE: 0 }, 0,
                               Math.abs(e0), false, task);
  }

  /** A new goal, bumpless: every stored error moves by old - new (base.Controller.retarget). */
  setGoal(p_g) {
    const shift = this.p_g - p_g;
    this.p_g = p_g;
    this.e1 += shift;
    this.e2 += shift;
    this.fullObs[0] += shift;
    this.cstate = this.ctrl.retarget(this.cstate, shift);
  }

  /** Push the ball: add dv (m/s) to its velocity along the beam. */
  push(dv) {
    this.data.qvel[this.idx.ball_dof] += dv;
  }

  drone() {
    const { data, idx } = this, q = idx.drone_qpos, v = idx.drone_dof, r = 9 * idx.drone_body;
    const x = data.xmat;
    return [[data.qpos[q], data.qpos[q + 1], data.qpos[q + 2]],
            [data.qvel[v], data.qvel[v + 1], data.qvel[v + 2]],
            [[x[r], x[r + 1], x[r + 2]], [x[r + 3], x[r + 4], x[r + 5]], [x[r + 6], x[r + 7], x[r + 8]]],
            [data.qvel[v + 3], data.qvel[v + 4], data.qvel[v + 5]]];
  }

  /** One 60 Hz decision: controller and command law, n_low SE(3) periods of n_sub
   * mj_steps each, observation and termination. A terminated episode stays frozen. */
  step() {
    if (this.done) return;
    const { mujoco, model, data, idx, task } = this;
    const d = decide(task, this.ctrl, this.cstate, this.fullObs, this.vCmd, this.ctrl.vMax);
    for (let i = 0; i < task.n_low; i++) {
      const [pos, vel, rot, omega] = this.drone();
      const out = geoControl(this.cfg.geo, this.geo, pos, vel, rot, omega, task.tip_xy, d.vCmd);
      this.geo = out.s;
      data.ctrl.set(out.thrusts);
      for (let j = 0; j < task.n_sub; j++) mujoco.mj_step(model, data);
    }
    const meas = [data.qpos[idx.ball_qpos], data.qvel[idx.ball_dof], data.qpos[idx.beam_qpos],
                  data.qvel[idx.beam_dof]];
    const o = observe(task, meas, this.e1, this.e2, this.p_g, d.a, d.vCmd);
    this.k += 1;
    this.metric = metricUpdate(this.metric, this.k, Math.abs(o.fullObs[0]), o.done, task);
    this.e2 = this.e1;
    this.e1 = o.fullObs[0];
    this.fullObs = o.fullObs;
    this.vCmd = d.vCmd;
    this.cstate = d.cstate;
    this.done = o.done;
  }

  get t() { return this.k / this.task.high_level_hz; }
  get e() { return this.fullObs[0]; }

  /** SR's verdict so far: |e| < success_tol now, never terminated (evaluate.metric_finish). */
  verdict() {
    const m = this.metric;
    return { success: !m.terminated && m.finalAbsE < this.task.success_tol,
             terminated: m.terminated, absE: m.finalAbsE,
             settledSince: m.lastOut < this.k ? (m.lastOut + 1) / this.task.high_level_hz : null };
  }
}
