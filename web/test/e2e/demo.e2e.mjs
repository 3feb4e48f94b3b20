// Browser test of the dashboard against a real `tandem demo` (the server in-process, real agent
// processes, real database), in headless Debian Chromium driven by playwright-core.
//
//   npm run e2e      (builds web/dist, then runs this file)
//
// Environment: TANDEM_DEMO_BIN (the `tandem` tool; default ../target/debug/tandem, else
// ../target/release/tandem), TANDEM_AGENT_BIN (default: next to `tandem`), CHROMIUM (default
// /usr/bin/chromium), TANDEM_E2E_HEAP_S (seconds of heap sampling on the board, default 120),
// TANDEM_E2E_TIL_S (TIL session length, default 70 s: the identification wants about a minute
// of perturbations), TANDEM_LAR_BIN (the `lar` CLI; default ../target/debug/lar).
//
// Every check is asserted (PASS or FAIL, exit 1 on any FAIL); nothing is faked or skipped.

import { foxgloveCheck, wrongOpcodeIsRefused } from "../foxglove/foxglove.check.mjs";
import { execFileSync, spawn } from "node:child_process";
import { existsSync, mkdirSync, mkdtempSync, rmSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

const here = dirname(fileURLToPath(import.meta.url));
const webDir = resolve(here, "../..");
const repo = resolve(webDir, "..");
const artifacts = join(webDir, "test", "artifacts");
mkdirSync(artifacts, { recursive: true });

const results = [];
const liveFrames = {};
const liveSamples = [];
const trippedAgents = new Set();
let failed = false;
const pass = (name, detail = "") => { results.push(["PASS", name, detail]); console.log(`PASS    ${name}${detail ? ` — ${detail}` : ""}`); };
const fail = (name, why) => { failed = true; results.push(["FAIL", name, why]); console.log(`FAIL    ${name} — ${why}`); };
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

function demoBin() {
  if (process.env.TANDEM_DEMO_BIN) return process.env.TANDEM_DEMO_BIN;
  for (const p of ["target/debug/tandem", "target/release/tandem"]) if (existsSync(join(repo, p))) return join(repo, p);
  throw new Error("no tandem binary: cargo build -p tools -p agent (or set TANDEM_DEMO_BIN)");
}

/** The `lar` CLI the cargo tests built (target/debug/lar, else target/release/lar). */
function larBin() {
  if (process.env.TANDEM_LAR_BIN) return process.env.TANDEM_LAR_BIN;
  for (const p of ["target/debug/lar", "target/release/lar"]) if (existsSync(join(repo, p))) return join(repo, p);
  throw new Error("no lar binary: cargo build -p lar-core (or set TANDEM_LAR_BIN)");
}

/** Start `tandem demo` on a free port; resolves with its URL once it prints it. */
function startDemo(dataDir) {
  const args = ["demo", "--bind", "127.0.0.1:0", "--data-dir", dataDir, "--web-dir", join(webDir, "dist"), "--no-build-web"];
  if (process.env.TANDEM_AGENT_BIN) args.push("--agent-bin", process.env.TANDEM_AGENT_BIN);
  const child = spawn(demoBin(), args, { stdio: ["ignore", "pipe", "pipe"], env: { ...process.env, RUST_LOG: process.env.RUST_LOG ?? "warn" } });
  let stderr = "";
  child.stderr.on("data", (d) => { stderr += d; });
  const url = new Promise((res, rej) => {
    let out = "";
    child.stdout.on("data", (d) => {
      out += d;
      const m = /TANDEM_DEMO_URL=(\S+)/.exec(out);
      if (m) res(m[1]);
    });
    child.on("exit", (code) => rej(new Error(`tandem demo exited (${code}) before serving:\n${stderr.slice(-2000)}`)));
    setTimeout(() => rej(new Error(`tandem demo printed no URL in 120 s:\n${stderr.slice(-2000)}`)), 120_000);
  });
  return { child, url, stderr: () => stderr };
}

async function main() {
  const tmp = mkdtempSync(join(tmpdir(), "tandem-e2e-"));
  const demo = startDemo(join(tmp, "data"));
  const base = await demo.url;
  console.log(`tandem demo at ${base}`);

  const context = await chromium.launchPersistentContext(join(tmp, "profile"), {
    executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
    headless: true,
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-quic",
      "--no-first-run", "--disable-component-update", "--disable-sync", "--enable-precise-memory-info"],
    viewport: { width: 1280, height: 800 },
  });
  const page = context.pages()[0] ?? await context.newPage();
  const consoleErrors = [];
  page.on("console", (m) => { if (m.type() === "error") consoleErrors.push(m.text()); });
  page.on("pageerror", (e) => consoleErrors.push(String(e)));
  // Live-view frames by type (printed at the end: what the server actually sent).
  page.on("websocket", (ws) => ws.on("framereceived", ({ payload }) => {
    const type = /"type":"([a-z_]+)"/.exec(String(payload))?.[1] ?? "?";
    liveFrames[type] = (liveFrames[type] ?? 0) + 1;
    if (type === "safety_event" || type === "snapshot") liveSamples.push(String(payload).slice(0, 300));
    if (type === "safety_event") {
      const agent = /"agent_id":(\d+)/.exec(String(payload))?.[1];
      if (agent) trippedAgents.add(Number(agent));
    }
  }));
  try {
    await run(page, context, base);
  } catch (e) {
    fail("run", String(e?.stack ?? e));
    await page.screenshot({ path: join(artifacts, "failure.png") }).catch(() => undefined);
  }
  console.log(`live-view frames received by type: ${JSON.stringify(liveFrames)}`);
  for (const f of liveSamples.slice(0, 5)) console.log(`  ${f}`);
  const csp = consoleErrors.filter((t) => /Content Security Policy/i.test(t));
  if (csp.length) fail("no CSP violations", csp.slice(0, 3).join(" | "));
  else pass("no CSP violations");
  if (consoleErrors.length) console.log(`console errors (${consoleErrors.length}):\n  ${consoleErrors.slice(0, 10).join("\n  ")}`);
  await context.close();

  // Ctrl-C: the demo stops its agents and exits cleanly.
  const exited = new Promise((r) => demo.child.on("exit", (code, sig) => r({ code, sig })));
  demo.child.kill("SIGINT");
  const ex = await Promise.race([exited, sleep(20_000).then(() => null)]);
  if (ex && ex.code === 0) pass("Ctrl-C stops tandem demo and its agents", "exit 0");
  else { fail("Ctrl-C stops tandem demo and its agents", JSON.stringify(ex)); demo.child.kill("SIGKILL"); }
  if (failed) {
    // keep the demo's database and agent logs for the post-mortem; print the logs' tails
    const { readdirSync, readFileSync } = await import("node:fs");
    for (const d of readdirSync(join(tmp, "data")).filter((x) => x.endsWith("-agents"))) {
      for (const a of readdirSync(join(tmp, "data", d))) {
        const log = join(tmp, "data", d, a, "agent.log");
        if (!existsSync(log)) continue;
        const lines = readFileSync(log, "utf8").trim().split("\n");
        console.log(`--- ${a} (${log}), last lines:\n  ${lines.slice(-6).join("\n  ")}`);
      }
    }
    console.log(`demo data kept in ${tmp}`);
  } else rmSync(tmp, { recursive: true, force: true });

  console.log(`\nsummary: ${results.filter((r) => r[0] === "PASS").length} pass, ${results.filter((r) => r[0] === "FAIL").length} fail`);
  console.log(`screenshots in ${artifacts}`);
  process.exit(failed ? 1 : 0);
}

async function api(page, method, path, body) {
  return page.evaluate(async ([method, path, body]) => {
    const r = await fetch(`/api/v1${path}`, { method, headers: body ? { "content-type": "application/json" } : {}, body: body ? JSON.stringify(body) : undefined });
    const text = await r.text();
    let json = null;
    try { json = JSON.parse(text); } catch { /* not JSON */ }
    return { status: r.status, json };
  }, [method, path, body]);
}

/** The board's tiles: label, phase and the live sample counter (data-samples, 4 Hz). */
async function boardTiles(page) {
  return page.$$eval("article.tile", (els) => els.map((e) => ({
    label: e.getAttribute("aria-label") ?? "", text: e.textContent ?? "",
    samples: e.dataset.samples === undefined ? null : Number(e.dataset.samples),
    canvases: e.querySelectorAll("canvas").length,
    rect: (({ x, y, width, height }) => ({ x, y, width, height }))(e.getBoundingClientRect()),
  })));
}
const byName = (tiles, name) => tiles.find((t) => t.label.startsWith(name));

/** Poll until `f()` returns a truthy value or `ms` pass; returns the last value. */
async function until(f, ms, every = 500) {
  const t0 = Date.now();
  let v;
  while (Date.now() - t0 < ms) {
    v = await f();
    if (v) return v;
    await sleep(every);
  }
  return v;
}

/** Tiles whose live sample counter advanced between two readings. */
function advanced(before, after) {
  return after.filter((t) => {
    const b = before.find((x) => x.label.split(",")[0] === t.label.split(",")[0]);
    return t.samples !== null && b?.samples !== null && b !== undefined && t.samples > b.samples;
  }).map((t) => t.label.split(",")[0]);
}

async function gotoBoard(page, base) {
  await page.goto(`${base}#/board`);
  await page.waitForFunction(() => document.querySelectorAll("article.tile").length >= 3, null, { timeout: 20_000 });
}

async function run(page, context, base) {
  const names = ["Ada Lovelace", "Bram Stoker", "Clara Schumann"];
  // ---------------------------------------------------------------- sign-in
  await page.goto(base);
  await page.waitForSelector("#email", { timeout: 15_000 });
  await page.fill("#email", "therapist@demo.tandem");
  await page.fill("#password", "tandem-demo");
  await page.click("button[type=submit]");
  await page.waitForSelector("article.tile", { timeout: 20_000 });
  pass("sign in as the demo therapist");

  // ---------------------------------------------------------------- board: three patients
  await page.waitForFunction(() => document.querySelectorAll("article.tile").length >= 3, null, { timeout: 15_000 });
  let tiles = await boardTiles(page);
  const missing = names.filter((n) => !byName(tiles, n));
  if (missing.length === 0) pass("board shows the three demo patients", tiles.map((t) => t.label).join("; "));
  else fail("board shows the three demo patients", `missing ${missing.join(", ")}; tiles: ${JSON.stringify(tiles.map((t) => t.label))}`);
  for (const n of ["Ada Lovelace", "Clara Schumann"]) {
    if (byName(tiles, n)?.label.includes("TOOL")) pass(`${n}'s tile is in TOOL replay`);
    else fail(`${n}'s tile is in TOOL replay`, String(byName(tiles, n)?.label));
  }
  if (byName(tiles, "Bram Stoker")?.text.includes("TIL")) pass("Bram Stoker's tile shows the scheduled TIL session");
  else fail("Bram Stoker's tile shows the scheduled TIL session", String(byName(tiles, "Bram Stoker")?.text));

  const agentsUp = await until(async () => {
    const a = (await api(page, "GET", "/agents")).json ?? [];
    return a.length > 0 && a.every((x) => x.last_seen_at) ? a : null;
  }, 30_000);
  if (agentsUp) pass("agents online", `${agentsUp.length} of ${agentsUp.length} agents have connected`);
  else fail("agents online", "not every demo agent connected within 30 s (agent logs under the demo's data dir)");

  // Live, changing plots on the two TOOL tiles.
  const t0 = await boardTiles(page);
  const liveTool = await until(async () => {
    const adv = advanced(t0, await boardTiles(page));
    return adv.length >= 2 ? adv : null;
  }, 20_000);
  if (liveTool) pass("board plots change with live telemetry", `advancing: ${liveTool.join(", ")}`);
  else fail("board plots change with live telemetry", `advancing tiles: ${JSON.stringify(advanced(t0, await boardTiles(page)))}`);

  // ---------------------------------------------------------------- live session (TOOL, running)
  const sessions = (await api(page, "GET", "/sessions")).json ?? [];
  const patients = (await api(page, "GET", "/patients")).json ?? [];
  const pid = (n) => patients.find((p) => p.name === n)?.id;
  const adaTool = sessions.find((s) => s.kind === "TOOL" && s.state === "running" && s.patient_id === pid("Ada Lovelace"));
  const claraTool = sessions.find((s) => s.kind === "TOOL" && s.state === "running" && s.patient_id === pid("Clara Schumann"));
  const til = sessions.find((s) => s.kind === "TIL" && s.state === "scheduled" && s.master_agent_id && s.patient_id === pid("Bram Stoker"));
  if (!adaTool) throw new Error(`no running TOOL session of Ada: ${JSON.stringify(sessions)}`);
  if (!til) throw new Error(`no scheduled TIL session of Bram: ${JSON.stringify(sessions)}`);
  await page.goto(`${base}#/sessions/${adaTool.id}`);
  await page.waitForSelector("button.estop.big", { timeout: 10_000 });
  await sleep(2500);
  await page.screenshot({ path: join(artifacts, "session.png"), fullPage: true });
  pass("live session view of the running TOOL session", `screenshot session.png (session ${adaTool.id})`);

  // ---------------------------------------------------------------- e-stop → safe state, then the alert is acknowledged by keyboard
  // E-stop a TOOL session whose agent has not tripped yet (a tripped agent is already in its
  // safe state and reports nothing new): the agent must answer this press.
  const target = [adaTool, claraTool].find((s) => s && !trippedAgents.has(s.home_agent_id));
  if (!target) throw new Error(`every TOOL agent tripped before the e-stop check: ${[...trippedAgents].join(", ")}`);
  await page.goto(`${base}#/sessions/${target.id}`);
  await page.waitForSelector("button.estop.big", { timeout: 10_000 });
  await sleep(1000);
  await page.click("button.estop.big");
  const estop = await until(() => page.$eval(".estop-status", (e) => ({ state: e.dataset.state ?? "", text: e.textContent ?? "" })
  ).then((s) => (s.state === "safe" || s.state === "failed" || s.state === "offline" ? s : null)), 15_000);
  if (estop?.state === "safe") pass("e-stop reaches the agent, which reports the safe state", `session ${target.id}: ${estop.text}`);
  else fail("e-stop reaches the agent, which reports the safe state", JSON.stringify(estop ?? await page.$eval(".estop-status", (e) => e.textContent)));

  const alert = await until(() => page.$$eval(".alerts .alert", (els) => els.map((e) => ({ id: Number(e.dataset.eventId), text: e.textContent ?? "" })))
    .then((a) => a.find((x) => /e stop/i.test(x.text)) ?? null), 15_000);
  if (!alert) fail("safety alert for the e-stop shown", "no alert in 15 s");
  else {
    pass("safety alert for the e-stop shown", alert.text.slice(0, 120));
    await page.keyboard.press("Alt+A");
    const focused = await page.evaluate(() => document.activeElement?.classList.contains("ack") ? Number(document.activeElement.getAttribute("data-event-id")) : null);
    await page.keyboard.press("Enter");
    // Alt+A focuses the newest alert (another trip may have arrived after the e-stop's)
    const acked = focused ?? alert.id;
    const gone = await until(() => page.$$eval(".alerts .alert", (els, id) => !els.some((e) => Number(e.dataset.eventId) === id), acked), 10_000);
    const list = await api(page, "GET", "/safety-events?unacknowledged=true");
    const stillOpen = Array.isArray(list.json) && list.json.some((e) => e.id === acked);
    if (focused !== null && gone && acked > 0 && list.status === 200 && !stillOpen) pass("alert acknowledged by keyboard (Alt+A, Enter): POST ack, alert gone", `event ${acked}`);
    else fail("alert acknowledged by keyboard (Alt+A, Enter): POST ack, alert gone",
      `focused ${focused}, gone ${gone}, event id ${acked} (${acked < 0 ? "live-only, no server id" : "server id"}), GET /safety-events → ${list.status}${stillOpen ? ", still unacknowledged" : ""}`);
  }

  // ---------------------------------------------------------------- TIL: start and stream
  await page.goto(`${base}#/sessions/${til.id}`);
  await page.waitForSelector("button.estop.big", { timeout: 10_000 });
  await page.click("button:text-is('Start')");
  const tilStart = Date.now();
  const afterStart = await until(async () => {
    const s = (await api(page, "GET", `/sessions/${til.id}`)).json;
    return s?.state === "running" ? s : null;
  }, 10_000);
  if (!afterStart) throw new Error(`TIL session ${til.id} did not start`);
  pass("start the TIL session", `session ${til.id} running`);
  // Only this session's plots are attached on this page: redraws mean its telemetry arrives.
  const r0 = await page.evaluate(() => globalThis.tandemFrameStats?.redraws ?? 0);
  const forces = await until(async () => {
    const r = await page.evaluate(() => globalThis.tandemFrameStats?.redraws ?? 0);
    const text = await page.$eval(".readout-row", (e) => e.textContent ?? "");
    return r - r0 > 20 && /-?\d+\.\d+ N/.test(text) ? { redraws: r - r0, text } : null;
  }, 20_000);
  if (forces) pass("TIL forces stream", `${forces.redraws} redraws; readout "${forces.text.slice(0, 90)}"`);
  else fail("TIL forces stream", "no TIL telemetry reached the live view in 20 s");
  await page.screenshot({ path: join(artifacts, "session-til.png"), fullPage: true });
  // The live identification: running estimates of M, B, K plotted as the perturbations come.
  const liveIdent = await until(() => page.evaluate(() => {
    const sec = document.querySelector(".live-identification");
    const n = Number(sec?.dataset.estimates ?? 0);
    const plots = sec?.querySelectorAll("canvas").length ?? 0;
    return n >= 3 && plots >= 3 ? { n, plots, text: sec?.querySelector(".live-ident-verdict")?.textContent ?? "" } : null;
  }), 30_000);
  if (liveIdent) pass("TIL view plots the live identification as it runs", `${liveIdent.n} estimates, ${liveIdent.plots} plots; "${liveIdent.text.slice(0, 140)}"`);
  else fail("TIL view plots the live identification as it runs", "no running estimates on the session page in 30 s");
  // The onsets the live identification detected are counted (and dashed on the energy plot).
  const onsetText = await until(async () => {
    const text = await page.$eval(".readout-row", (e) => e.textContent ?? "");
    const n = Number(/onsets (\d+)/.exec(text)?.[1] ?? 0);
    return n >= 2 ? { n, text } : null;
  }, 20_000);
  if (onsetText) pass("TIL view counts the detected perturbation onsets", `readout "${onsetText.text.slice(0, 120)}"`);
  else fail("TIL view counts the detected perturbation onsets", `readout "${await page.$eval(".readout-row", (e) => e.textContent ?? "")}"`);

  // ---------------------------------------------------------------- board with three live sessions: fps
  await gotoBoard(page, base);
  const b0 = await boardTiles(page);
  const live3 = await until(async () => {
    const adv = advanced(b0, await boardTiles(page));
    return adv.length >= 3 ? adv : null;
  }, 20_000);
  if (live3) pass("three live sessions on the board", live3.join(", "));
  else fail("three live sessions on the board", `advancing: ${JSON.stringify(advanced(b0, await boardTiles(page)))}`);
  const f0 = await boardTiles(page);
  const fps = await page.evaluate(() => new Promise((resolve) => {
    let n = 0;
    const t0 = performance.now();
    const f = () => {
      n++;
      const dt = performance.now() - t0;
      if (dt < 10_000) requestAnimationFrame(f);
      else resolve(n / (dt / 1000));
    };
    requestAnimationFrame(f);
  }));
  const liveDuringFps = advanced(f0, await boardTiles(page));
  console.log(`MEASURED board requestAnimationFrame rate over 10 s: ${fps.toFixed(1)} frames/s with ${liveDuringFps.length} live tiles (${liveDuringFps.join(", ")})`);
  if (liveDuringFps.length >= 3 && fps >= 30) pass("board renders at >= 30 frames/s with three live sessions", `${fps.toFixed(1)} fps`);
  else fail("board renders at >= 30 frames/s with three live sessions", `${fps.toFixed(1)} fps, ${liveDuringFps.length} live tiles`);
  await page.screenshot({ path: join(artifacts, "board.png") });
  pass("screenshot", "board.png (1280×800, three live sessions)");

  // ---------------------------------------------------------------- TIL: stop, report
  // The identification wants about a minute of perturbations.
  const tilS = Number(process.env.TANDEM_E2E_TIL_S ?? 70);
  const left = tilS * 1000 - (Date.now() - tilStart);
  if (left > 0) await sleep(left);
  await page.goto(`${base}#/sessions/${til.id}`);
  await page.waitForSelector("button:text-is('Stop (completed)'):not([disabled])", { timeout: 10_000 });
  await page.click("button:text-is('Stop (completed)')");
  const afterStop = await until(async () => {
    const s = (await api(page, "GET", `/sessions/${til.id}`)).json;
    return s?.state === "completed" ? s : null;
  }, 10_000);
  if (afterStop) pass("stop the TIL session", `after ${((Date.now() - tilStart) / 1000).toFixed(0)} s`);
  else fail("stop the TIL session", JSON.stringify((await api(page, "GET", `/sessions/${til.id}`)).json));
  // The final live estimate: on the page, with enough data, and equal to `lar identify` of the
  // exported recording.
  {
    const shown = await until(() => page.evaluate(() => {
      const sec = document.querySelector(".live-identification");
      return sec?.dataset.final === "true" ? { enough: sec.dataset.enough, n: Number(sec.dataset.estimates), text: sec.querySelector(".live-ident-verdict")?.textContent ?? "" } : null;
    }), 30_000);
    await page.screenshot({ path: join(artifacts, "session-til-identification.png"), fullPage: true });
    const hist = (await api(page, "GET", `/sessions/${til.id}/identification/live`)).json;
    const fin = hist?.estimates?.at(-1);
    const csv = await page.evaluate(async (id) => (await fetch(`/api/v1/sessions/${id}/recording?format=csv`)).text(), til.id);
    const dir = mkdtempSync(join(tmpdir(), "tandem-e2e-csv-"));
    const path = join(dir, "til.csv");
    writeFileSync(path, csv);
    let offline = null;
    try {
      offline = JSON.parse(execFileSync(larBin(), ["identify", "--input", path], { encoding: "utf8" }));
    } catch (e) {
      offline = { error: String(e).slice(0, 300) };
    }
    rmSync(dir, { recursive: true, force: true });
    // Equal to rounding: `lar identify` takes the sample rate from the CSV's `t` column (the
    // master's loop clock), the server the recording's nominal rate, so the filters' designs may
    // differ in the last digits (exact equality on the same samples and rate is asserted in
    // server/tests/live_identification.rs).
    const same = (x, y) => Math.abs(x - y) <= 1e-9 * Math.abs(y);
    const axesEqual = fin?.final && offline?.axes && fin.axes.every((a) => {
      const o = offline.axes[a.axis];
      return o && same(a.m, o.m) && same(a.b, o.b) && same(a.k, o.k);
    });
    const detail = fin?.axes?.map((a) => `${a.axis}: M ${a.m?.toFixed(3)} B ${a.b?.toFixed(2)} K ${a.k?.toFixed(1)}, ${a.usable_perturbations} perturbations`).join("; ");
    if (shown && axesEqual) pass("final live estimate equals `lar identify` of the exported recording", `${hist.estimates.length} estimates over ${fin.data_s.toFixed(1)} s; ${detail}`);
    else fail("final live estimate equals `lar identify` of the exported recording", `shown ${JSON.stringify(shown)}; final ${JSON.stringify(fin).slice(0, 300)}; lar ${JSON.stringify(offline).slice(0, 300)}`);
    // Converging: many identified estimates; the M interval over the first half of the data
    // (median: a bootstrap over two or three windows can be narrow by accident) is wider than
    // the final one, and the estimate ends closer to its final value than it started.
    const identified = (hist?.estimates ?? []).filter((e) => e.axes.every((a) => a.m !== null));
    const w = (e) => Math.max(...e.axes.map((a) => a.relative_half_width?.m ?? Infinity));
    const median = (v) => { const s = [...v].sort((x, y) => x - y); return s.length ? s[Math.floor(s.length / 2)] : NaN; };
    const half = identified.filter((e) => e.data_s <= (fin?.data_s ?? 0) / 2);
    const [w0, w1] = [median(half.map(w)), fin ? w(fin) : NaN];
    const dev = (e) => Math.max(...e.axes.map((a, i) => Math.abs(a.m / fin.axes[i].m - 1)));
    const [d0, d1] = identified.length >= 2 && fin ? [dev(identified[0]), dev(identified.at(-2))] : [NaN, NaN];
    if (identified.length >= 10 && w1 < w0 && d1 < d0) pass("the live estimate converges", `${identified.length} identified estimates; M interval median ±${(100 * w0).toFixed(1)} % over the first half → ±${(100 * w1).toFixed(1)} % final; M off its final value by ${(100 * d0).toFixed(1)} % first, ${(100 * d1).toFixed(2)} % last`);
    else fail("the live estimate converges", `${identified.length} identified estimates, M half-width median ${w0} → ${w1}, deviation ${d0} → ${d1}`);
    if (shown?.enough === "true" && fin?.enough) pass("the TIL view says the session has enough data", shown.text.slice(0, 200));
    else fail("the TIL view says the session has enough data", `${JSON.stringify(shown)}`);
  }

  await page.goto(`${base}#/sessions/${til.id}/report`);
  const identT0 = Date.now();
  const ident = await until(async () => {
    const r = await api(page, "GET", `/sessions/${til.id}/identification`);
    return r.status === 200 && r.json?.status !== "pending" ? r : null;
  }, 300_000, 2000);
  console.log(`MEASURED identification job: ${((Date.now() - identT0) / 1000).toFixed(1)} s after the stop`);
  if (ident?.json?.status === "done" && ident.json.axes?.length) {
    const shown = await until(() => page.evaluate(() => {
      const t = document.querySelector("main table.ident");
      const sweepPlots = document.querySelectorAll("main .sweep canvas").length;
      return t && sweepPlots >= 5 ? { rows: t.querySelectorAll("tbody tr").length, sweepPlots } : null;
    }), 15_000);
    await sleep(500);
    await page.screenshot({ path: join(artifacts, "report.png"), fullPage: true });
    const pooled = ident.json.axes.find((a) => a.method === "pooled");
    if (shown) pass("identification report shows the table and sweep plots", `${shown.rows} table rows, ${shown.sweepPlots} sweep plots; pooled M ${pooled?.m?.toFixed(3)} B ${pooled?.b?.toFixed(2)} K ${pooled?.k?.toFixed(1)}`);
    else fail("identification report shows the table and sweep plots", (await page.$eval("main", (m) => m.textContent ?? "")).slice(0, 300));
  } else {
    await page.screenshot({ path: join(artifacts, "report.png"), fullPage: true });
    fail("identification report shows the table and sweep plots", `GET /sessions/${til.id}/identification → ${ident?.status} ${JSON.stringify(ident?.json ?? null).slice(0, 300)}`);
  }

  // ---------------------------------------------------------------- approve → Bram's tile in TOOL
  const bram = pid("Bram Stoker");
  const rx = (await api(page, "GET", `/patients/${bram}/prescriptions`)).json ?? [];
  const proposed = rx.find((p) => p.status === "proposed" && p.source_session_id === til.id);
  if (!proposed) fail("approve the proposed prescription", `no prescription proposed from session ${til.id}: ${JSON.stringify(rx).slice(0, 300)}`);
  else {
    await page.goto(`${base}#/patients/${bram}/prescriptions`);
    // The counterfactual preview next to the Bode plot: the proposed prescription replayed on the
    // simulated home robot under the TIL session's recorded patient force.
    const pv = await until(() => page.evaluate(() => {
      const col = document.querySelector(".rx-preview .preview-candidate");
      const plots = col?.querySelectorAll("canvas").length ?? 0;
      const peaks = col?.querySelectorAll(".preview-peaks tbody tr").length ?? 0;
      const trip = col?.querySelector(".preview-trip")?.textContent ?? "";
      const meta = document.querySelector(".rx-preview .preview-out .meta")?.textContent ?? "";
      return plots > 0 && peaks >= 3 && trip ? { plots, peaks, trip, meta } : null;
    }), 20_000);
    if (pv) pass("prescription page shows the preview on the recorded hand force", `${pv.meta.slice(0, 120)}; ${pv.plots} plot(s), ${pv.peaks} peaks; "${pv.trip.slice(0, 100)}"`);
    else fail("prescription page shows the preview on the recorded hand force", (await page.$eval("main", (m) => m.textContent ?? "")).slice(0, 300));
    await page.click("button:has-text('Approve and dispatch')");
    const approved = await until(async () => ((await api(page, "GET", `/patients/${bram}/prescriptions`)).json ?? [])
      .find((p) => p.id === proposed.id && p.status === "approved"), 10_000);
    if (approved) pass("approve the proposed prescription", `v${approved.version}: ${approved.axes.map((a) => `M ${a.m.toFixed(2)} B ${a.b.toFixed(1)} K ${a.k.toFixed(0)}`).join("; ")}`);
    else fail("approve the proposed prescription", "not approved in 10 s");
    const startTool = await page.waitForSelector("button:has-text('Start TOOL session')", { timeout: 10_000 }).catch(() => null);
    if (startTool) {
      await startTool.click();
      await page.waitForSelector("a:has-text('running')", { timeout: 10_000 }).catch(() => undefined);
    }
    await page.screenshot({ path: join(artifacts, "prescription.png"), fullPage: true });
    await gotoBoard(page, base);
    const p0 = await boardTiles(page);
    const toolNow = await until(async () => {
      const t = await boardTiles(page);
      const b = byName(t, "Bram Stoker");
      return b?.label.includes("TOOL") && advanced(p0, t).includes("Bram Stoker") ? b : null;
    }, 20_000);
    if (toolNow) pass("approved: Bram Stoker's tile switches to TOOL and streams", toolNow.label);
    else fail("approved: Bram Stoker's tile switches to TOOL and streams", JSON.stringify(byName(await boardTiles(page), "Bram Stoker")?.label));
  }

  // ---------------------------------------------------------------- heap and layout over the soak, three live sessions
  await gotoBoard(page, base);
  await sleep(2000);
  await page.evaluate(() => {
    globalThis.__shift = 0;
    globalThis.__shifted = [];
    new PerformanceObserver((l) => {
      for (const e of l.getEntries()) {
        globalThis.__shift += e.value;
        for (const s of e.sources ?? []) {
          const n = s.node;
          globalThis.__shifted.push(`${n?.nodeName ?? "?"}.${n?.className ?? ""} "${(n?.textContent ?? "").slice(0, 40)}"`);
        }
      }
    }).observe({ type: "layout-shift" });
  });
  const cdp = await context.newCDPSession(page);
  await cdp.send("Performance.enable");
  const heap = async () => {
    const { metrics } = await cdp.send("Performance.getMetrics");
    return (metrics.find((m) => m.name === "JSHeapUsedSize")?.value ?? NaN) / 2 ** 20;
  };
  const heapS = Number(process.env.TANDEM_E2E_HEAP_S ?? 120);
  const samples = [];
  const s0 = await boardTiles(page);
  for (let t = 0; t <= heapS; t += 5) {
    await cdp.send("HeapProfiler.collectGarbage").catch(() => undefined);
    samples.push(await heap());
    if (t < heapS) await sleep(5000);
  }
  const s1 = await boardTiles(page);
  const liveSoak = advanced(s0, s1);
  const first = samples[0], last = samples[samples.length - 1], max = Math.max(...samples);
  console.log(`MEASURED JS heap on the board over ${heapS} s with ${liveSoak.length} live tiles (after GC, MiB): first ${first.toFixed(2)} last ${last.toFixed(2)} max ${max.toFixed(2)}; all: ${samples.map((s) => s.toFixed(2)).join(" ")}`);
  const half = Math.floor(samples.length / 2);
  const mean = (a) => a.reduce((x, y) => x + y, 0) / a.length;
  const drift = mean(samples.slice(half)) - mean(samples.slice(0, half));
  if (liveSoak.length < 3) fail("JS heap bounded over the soak with three live sessions", `only ${liveSoak.length} live tiles (${liveSoak.join(", ")})`);
  else if (max - first <= 4 && drift <= 2) pass("JS heap bounded over the soak with three live sessions", `max − first ${(max - first).toFixed(2)} MiB (≤ 4), second-half − first-half mean ${drift.toFixed(2)} MiB (≤ 2)`);
  else fail("JS heap bounded over the soak with three live sessions", `max − first ${(max - first).toFixed(2)} MiB, drift ${drift.toFixed(2)} MiB`);
  const shift = await page.evaluate(() => globalThis.__shift);
  const shifted = await page.evaluate(() => [...new Set(globalThis.__shifted)].slice(0, 5));
  const moved = s1.filter((t) => { const b = s0.find((x) => x.label.split(",")[0] === t.label.split(",")[0]); return !b || JSON.stringify(b.rect) !== JSON.stringify(t.rect); });
  console.log(`MEASURED layout shift on the board while streaming ${heapS} s: ${shift.toFixed(4)} (cumulative layout-shift score), tiles moved: ${moved.length}`);
  if (shift < 0.001 && moved.length === 0) pass("no layout shift while streaming", `layout-shift score ${shift.toFixed(4)}, tile boxes unchanged`);
  else fail("no layout shift while streaming", `layout-shift score ${shift.toFixed(4)}, tiles moved: ${moved.map((t) => t.label).join("; ") || "none"}; shifted: ${shifted.join(" | ")}`);

  // ---------------------------------------------------------------- TOOL validation (degrades without the server route)
  await page.goto(`${base}#/sessions/${adaTool.id}`);
  const val = await until(() => page.evaluate(() => {
    const sec = document.querySelector(".session-validation");
    const plots = sec?.querySelectorAll("canvas").length ?? 0;
    const text = sec?.textContent ?? "";
    return plots > 0 || /No validation trace|error/i.test(text) ? { plots, text } : null;
  }), 15_000);
  if (val?.plots) pass("TOOL validation plot (actual vs model-predicted)", val.text.slice(0, 160));
  else fail("TOOL validation plot (actual vs model-predicted)", `${val?.text?.slice(0, 200) ?? "nothing shown"} (needs GET /sessions/{id}/validation)`);

  // ---------------------------------------------------------------- patient page: progress plots, table, CSV
  {
    const bramId = pid("Bram Stoker");
    await page.goto(`${base}#/patients/${bramId}`);
    const prog = await until(() => page.evaluate(() => {
      const plots = document.querySelectorAll(".progress-plots canvas").length;
      const rows = document.querySelectorAll(".progress-table tbody tr").length;
      return plots >= 3 && rows >= 2 ? { plots, rows } : null;
    }), 15_000);
    const csv = await page.evaluate(async (id) => {
      const r = await fetch(`/api/v1/patients/${id}/progress?format=csv`);
      return { status: r.status, type: r.headers.get("content-type"), lines: (await r.text()).trim().split("\n").length };
    }, bramId);
    await page.screenshot({ path: join(artifacts, "patient.png"), fullPage: true });
    if (prog && csv.status === 200 && csv.type?.startsWith("text/csv") && csv.lines >= 3) pass("patient page shows progress plots and table; CSV downloads", `${prog.plots} plots, ${prog.rows} rows; CSV ${csv.lines} lines`);
    else fail("patient page shows progress plots and table; CSV downloads", `${JSON.stringify(prog)} ${JSON.stringify(csv)}`);
  }

  // ---------------------------------------------------------------- Foxglove WebSocket, checked by @foxglove/ws-protocol
  {
    const tok = await page.evaluate(async () => {
      const r = await fetch("/api/v1/auth/tokens", { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify({ name: "foxglove check", expires_in_days: 1 }) });
      return r.ok ? (await r.json()).token : null;
    });
    if (!tok) fail("Foxglove client (@foxglove/ws-protocol) receives schema-valid messages", "could not make a token");
    else {
      const r = await foxgloveCheck(base, tok);
      if (r.ok) pass("Foxglove client (@foxglove/ws-protocol) receives schema-valid messages", r.detail);
      else fail("Foxglove client (@foxglove/ws-protocol) receives schema-valid messages", r.detail);
    }
    const w = await wrongOpcodeIsRefused();
    if (w.ok) pass("Foxglove client refuses a frame with a wrong opcode", w.detail);
    else fail("Foxglove client refuses a frame with a wrong opcode", w.detail);
  }

  // ---------------------------------------------------------------- no safety event the test did not cause
  // The only trip this test causes is its e-stop; any other event (an acceleration limit on a
  // replay, a deadline miss, a silent peer when the TIL session stopped) is a defect.
  const events = await api(page, "GET", "/safety-events?limit=1000");
  if (events.status !== 200 || !Array.isArray(events.json)) fail("no unexpected safety events over the whole demo", `GET /safety-events → ${events.status}`);
  else {
    const unexpected = events.json.filter((e) => !String(e.reason).startsWith("e_stop"));
    const summary = events.json.map((e) => `${e.reason}@agent ${e.agent_id}`).join(", ");
    if (unexpected.length === 0 && events.json.length > 0) pass("no unexpected safety events over the whole demo", `${events.json.length} event(s), all from the test's e-stop: ${summary}`);
    else fail("no unexpected safety events over the whole demo", `${unexpected.length} unexpected of ${events.json.length}: ${unexpected.map((e) => `${e.reason} (agent ${e.agent_id}, session ${e.session_id}, t ${e.t_s} s): ${e.detail ?? ""}`).join(" | ").slice(0, 800)}`);
  }


}

main().catch((e) => { console.error(e); process.exit(1); });
