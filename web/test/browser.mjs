// The page in a real browser (make web-test): headless Chromium loads it from the static
// server, runs 10 s of each controller from the fixed start of reference.json, and the final
// ball error must equal the C-engine rollout's (ballbeam_mjx/experiments/web.py) within
// final_e_tol_m. Writes web/gen/web_test.json (errors, sizes and load times of what the page
// fetched) and, with --screenshot PATH, the page after the RL run.
// Usage: node web/test/browser.mjs [--screenshot docs/web.png]
import { execFileSync } from "node:child_process";
import fs from "node:fs";
import os from "node:os";
import path from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";
import { serve } from "../serve.mjs";

const WEB = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "..");
const CHROMIUM = process.env.CHROMIUM || "/usr/bin/chromium";
const FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync"];
const args = process.argv.slice(2);
const shot = args.includes("--screenshot") ? args[args.indexOf("--screenshot") + 1] : null;

function fail(msg) {
  console.error(`web-test: ${msg}`);
  process.exit(1);
}

async function runOne(page, base, name, ref) {
  const t0 = Date.now();
  await page.goto(`${base}/web/?test=${name}&cap=${ref.runs[name].v_max}&p_b=${ref.start_p_b}`);
  await page.waitForFunction(() => window.webTest !== undefined, null, { timeout: 120000 });
  const out = await page.evaluate(() => window.webTest);
  if (out.error) fail(`the page failed (${name}): ${out.error}`);
  const want = ref.runs[name];
  const traceDiff = out.e.reduce((m, e, i) => Math.max(m, Math.abs(e - want.e[i])), 0);
  return { controller: name, v_max: out.v_max, final_e_browser_m: out.final_e,
           final_e_c_engine_m: want.final_e, abs_diff_m: Math.abs(out.final_e - want.final_e),
           max_trace_diff_m: traceDiff, terminated: out.done, c_terminated: want.terminated,
           success: out.verdict.success, settled_since_s: out.verdict.settledSince,
           sim_10s_ms: out.sim_ms, load_ms: out.load_ms,
           wall_ms: Date.now() - t0, resources: out.resources };
}

/** The live page: a click on the beam moves the goal there, a key press pushes the ball,
 * the menu switches the controller. */
async function interact(page, base) {
  await page.goto(`${base}/web/`);
  await page.waitForFunction(() => window.ballbeam?.ep?.k > 30, null, { timeout: 60000 });
  const goal = 0.8;  // away from the ball: a click there is no drag
  const [x, y] = await page.evaluate((g) => {
    const { view, beamBody, ep } = window.ballbeam;
    const p = ep.data.xpos.subarray(3 * beamBody);
    const v = new view.camera.position.constructor(p[0] + g, p[1], p[2]).project(view.camera);
    const r = view.renderer.domElement.getBoundingClientRect();
    return [r.left + (v.x + 1) / 2 * r.width, r.top + (1 - v.y) / 2 * r.height];
  }, goal);
  await page.mouse.click(x, y);
  await page.keyboard.press("ArrowRight");
  const p_g = await page.evaluate(() => window.ballbeam.ep.p_g);
  await page.selectOption("#controller", "pid:0.1");
  const s = await page.evaluate(() => {
    const { ep, pushed } = window.ballbeam;
    return { pushed, controller: ep.ctrl.name, v_max: ep.ctrl.vMax, p_g_after_switch: ep.p_g };
  });
  s.p_g = p_g;
  const ok = Math.abs(s.p_g - goal) < 0.01 && s.pushed > 0 && s.controller === "pid" && s.v_max === 0.1;
  return { ...s, ok };
}

/** RL from the fixed start, pushed at 4 s: does it balance the ball again by 10 s? */
async function afterPush(page, base, ref) {
  await page.goto(`${base}/web/?test=rl&p_b=${ref.start_p_b}&push_at=4&push=0.3`);
  await page.waitForFunction(() => window.webTest !== undefined, null, { timeout: 120000 });
  const out = await page.evaluate(() => window.webTest);
  if (out.error) fail(`the page failed (push): ${out.error}`);
  return { push_m_s: 0.3, at_s: 4, final_e_m: out.final_e, success: out.verdict.success };
}

const ref = JSON.parse(fs.readFileSync(path.join(WEB, "gen", "reference.json"), "utf8"));
if (!fs.existsSync(CHROMIUM)) fail(`no Chromium at ${CHROMIUM} (make web-test installs Debian's)`);
const started = Date.now();
const server = await serve(0);
const base = `http://127.0.0.1:${server.address().port}`;
const profile = fs.mkdtempSync(path.join(os.tmpdir(), "ballbeam-chromium-"));
const context = await chromium.launchPersistentContext(profile, {
  executablePath: CHROMIUM, args: FLAGS, viewport: { width: 1160, height: 660 },
}).catch((e) => fail(e.message));
const version = context.browser()?.version() ?? "chromium";
const runs = [];
let interaction, pushed;
try {
  const page = await context.newPage();
  page.on("pageerror", (e) => console.error(`page error: ${e.message}`));
  interaction = await interact(page, base);
  pushed = await afterPush(page, base, ref);
  for (const name of ["pid", "rl"]) runs.push(await runOne(page, base, name, ref));
  if (shot) await page.screenshot({ path: shot });
} finally {
  await context.close();
  server.close();
  fs.rmSync(profile, { recursive: true, force: true });
}

const tol = ref.final_e_tol_m;
const sizes = {};
for (const r of runs[runs.length - 1].resources) sizes[r.name] = { bytes: r.bytes, ms: r.ms };
const report = { tol_m: tol, start_p_b: ref.start_p_b, duration_s: ref.duration_s,
                 chromium: version, node: process.version, c_engine: ref.engine,
                 runs: runs.map(({ resources, ...r }) => r), interaction, rl_after_push: pushed,
                 fetched: sizes,
                 created: new Date().toISOString(), command: "make web-test",
                 wall_s: (Date.now() - started) / 1000,
                 git_commit: execFileSync("git", ["rev-parse", "HEAD"], { cwd: WEB }).toString()
                   .trim(),
                 reference_provenance: ref.provenance };
fs.writeFileSync(path.join(WEB, "gen", "web_test.json"), JSON.stringify(report, null, 2) + "\n");
const mm = (m, digits = 3) => `${(m * 1e3).toFixed(digits)} mm`;
for (const r of report.runs) {
  console.log(`${r.controller} v_max ${r.v_max}: final e ${mm(r.final_e_browser_m)} in the ` +
              `browser, ${mm(r.final_e_c_engine_m)} in the C engine (|diff| ${mm(r.abs_diff_m, 4)}, ` +
              `trace ${mm(r.max_trace_diff_m, 4)}; tol ${mm(tol, 0)}); 10 s simulated in ` +
              `${r.sim_10s_ms.toFixed(0)} ms`);
}
for (const [name, s] of Object.entries(sizes)) {
  console.log(`  fetched ${name}: ${s.bytes} bytes in ${s.ms.toFixed(0)} ms`);
}
const i = interaction;
console.log(`interaction: goal click -> p_g ${i.p_g.toFixed(3)} m, pushed ${i.pushed} m/s, menu -> ` +
            `${i.controller} v_max ${i.v_max}: ${i.ok ? "ok" : "FAILED"}`);
console.log(`RL pushed by ${pushed.push_m_s} m/s at ${pushed.at_s} s: final e ` +
            `${mm(pushed.final_e_m)}, ${pushed.success ? "success" : "no success"}`);
if (!interaction.ok) fail("the page's controls do not work");
if (!pushed.success) fail("the RL policy does not balance the ball after a push");
const bad = report.runs.filter((r) => !(r.abs_diff_m <= tol) || r.terminated !== r.c_terminated);
if (bad.length) fail(`the browser differs from the C engine: ${bad.map((r) => r.controller)}`);
console.log("web-test: passed");
