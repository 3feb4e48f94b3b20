// Browser test of the dashboard against a real `server demo` (real agent processes, real
// database), in headless Debian Chromium driven by playwright-core.
//
//   npm run e2e      (builds web/dist, then runs this file)
//
// Environment: TANDEM_SERVER_BIN (default ../target/debug/server, else ../target/release/server),
// TANDEM_AGENT_BIN (default: next to the server), CHROMIUM (default /usr/bin/chromium),
// TANDEM_E2E_HEAP_S (seconds of heap sampling on the board, default 30; the issue's soak is 120).
//
// What the demo cannot show yet is reported as PENDING (with the reason) instead of being faked;
// everything else is asserted and fails the run.

import { spawn } from "node:child_process";
import { existsSync, mkdirSync, mkdtempSync, rmSync } from "node:fs";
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
let failed = false;
const pass = (name, detail = "") => { results.push(["PASS", name, detail]); console.log(`PASS    ${name}${detail ? ` — ${detail}` : ""}`); };
const pending = (name, why) => { results.push(["PENDING", name, why]); console.log(`PENDING ${name} — ${why}`); };
const fail = (name, why) => { failed = true; results.push(["FAIL", name, why]); console.log(`FAIL    ${name} — ${why}`); };
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

function serverBin() {
  if (process.env.TANDEM_SERVER_BIN) return process.env.TANDEM_SERVER_BIN;
  for (const p of ["target/debug/server", "target/release/server"]) if (existsSync(join(repo, p))) return join(repo, p);
  throw new Error("no server binary: cargo build -p server -p agent (or set TANDEM_SERVER_BIN)");
}

/** Start `server demo` on a free port; resolves with its URL once it prints it. */
function startDemo(dataDir) {
  const args = ["demo", "--bind", "127.0.0.1:0", "--data-dir", dataDir, "--web-dir", join(webDir, "dist"), "--no-build-web"];
  if (process.env.TANDEM_AGENT_BIN) args.push("--agent-bin", process.env.TANDEM_AGENT_BIN);
  const child = spawn(serverBin(), args, { stdio: ["ignore", "pipe", "pipe"], env: { ...process.env, RUST_LOG: process.env.RUST_LOG ?? "warn" } });
  let stderr = "";
  child.stderr.on("data", (d) => { stderr += d; });
  const url = new Promise((res, rej) => {
    let out = "";
    child.stdout.on("data", (d) => {
      out += d;
      const m = /TANDEM_DEMO_URL=(\S+)/.exec(out);
      if (m) res(m[1]);
    });
    child.on("exit", (code) => rej(new Error(`server demo exited (${code}) before serving:\n${stderr.slice(-2000)}`)));
    setTimeout(() => rej(new Error(`server demo printed no URL in 120 s:\n${stderr.slice(-2000)}`)), 120_000);
  });
  return { child, url, stderr: () => stderr };
}

async function main() {
  const tmp = mkdtempSync(join(tmpdir(), "tandem-e2e-"));
  const demo = startDemo(join(tmp, "data"));
  const base = await demo.url;
  console.log(`server demo at ${base}`);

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
  try {
    await run(page, context, base);
  } catch (e) {
    fail("run", String(e?.stack ?? e));
    await page.screenshot({ path: join(artifacts, "failure.png") }).catch(() => undefined);
  }
  const csp = consoleErrors.filter((t) => /Content Security Policy/i.test(t));
  if (csp.length) fail("no CSP violations", csp.slice(0, 3).join(" | "));
  else pass("no CSP violations");
  if (consoleErrors.length) console.log(`console errors (${consoleErrors.length}):\n  ${consoleErrors.slice(0, 10).join("\n  ")}`);
  await context.close();

  // Ctrl-C: the demo stops its agents and exits cleanly.
  const exited = new Promise((r) => demo.child.on("exit", (code, sig) => r({ code, sig })));
  demo.child.kill("SIGINT");
  const ex = await Promise.race([exited, sleep(20_000).then(() => null)]);
  if (ex && ex.code === 0) pass("Ctrl-C stops server demo and its agents", "exit 0");
  else { fail("Ctrl-C stops server demo and its agents", JSON.stringify(ex)); demo.child.kill("SIGKILL"); }
  rmSync(tmp, { recursive: true, force: true });

  console.log(`\nsummary: ${results.filter((r) => r[0] === "PASS").length} pass, ${results.filter((r) => r[0] === "PENDING").length} pending, ${results.filter((r) => r[0] === "FAIL").length} fail`);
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

async function run(page, context, base) {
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
  const tiles = await page.$$eval("article.tile", (els) => els.map((e) => ({ label: e.getAttribute("aria-label"), text: e.textContent })));
  const names = ["Ada Lovelace", "Bram Stoker", "Clara Schumann"];
  const missing = names.filter((n) => !tiles.some((t) => t.label?.startsWith(n)));
  if (missing.length === 0) pass("board shows the three demo patients", tiles.map((t) => t.label).join("; "));
  else fail("board shows the three demo patients", `missing ${missing.join(", ")}; tiles: ${JSON.stringify(tiles.map((t) => t.label))}`);
  const ada = tiles.find((t) => t.label?.startsWith("Ada"));
  if (ada?.label?.includes("TOOL")) pass("Ada Lovelace's tile is in TOOL replay");
  else fail("Ada Lovelace's tile is in TOOL replay", String(ada?.label));
  const bram = tiles.find((t) => t.label?.startsWith("Bram"));
  if (bram?.text?.includes("TIL")) pass("Bram Stoker's tile shows the scheduled TIL session");
  else fail("Bram Stoker's tile shows the scheduled TIL session", String(bram?.text));

  // Live data: agents online and telemetry changing the plots.
  const agents = await api(page, "GET", "/agents");
  const seen = (agents.json ?? []).filter((a) => a.last_seen_at);
  const redraws0 = await page.evaluate(() => globalThis.tandemFrameStats?.redraws ?? 0);
  await sleep(3000);
  const redraws1 = await page.evaluate(() => globalThis.tandemFrameStats?.redraws ?? 0);
  const canvases = await page.$$eval("article.tile canvas", (c) => c.length);
  const liveTiles = canvases;
  if (seen.length === 0) pending("agents online", `no demo agent has connected (${(agents.json ?? []).length} registered; \`agent run --server …\` not on this branch yet — see the agent logs under the demo's data dir)`);
  else pass("agents online", `${seen.length} of ${(agents.json ?? []).length} agents have connected`);
  if (redraws1 > redraws0) pass("board plots change with live telemetry", `${redraws1 - redraws0} redraws in 3 s, ${liveTiles} plot canvases`);
  else pending("board plots change with live telemetry", `0 redraws in 3 s (${liveTiles} plot canvases): no telemetry reaches the live view while the agents are not connected`);
  await page.screenshot({ path: join(artifacts, "board.png"), fullPage: true });
  pass("screenshot", "board.png");

  // ---------------------------------------------------------------- fps and heap on the board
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
  console.log(`MEASURED board requestAnimationFrame rate over 10 s: ${fps.toFixed(1)} frames/s (${liveTiles} tile plots, live redraws ${redraws1 > redraws0 ? "yes" : "no"})`);
  if (redraws1 > redraws0) {
    if (fps >= 30) pass("board renders at >= 30 frames/s with live sessions", `${fps.toFixed(1)} fps`);
    else fail("board renders at >= 30 frames/s with live sessions", `${fps.toFixed(1)} fps`);
  } else pending("board renders at >= 30 frames/s with three live sessions", `measured ${fps.toFixed(1)} fps, but with no live data streaming (agents not connected)`);

  const cdp = await context.newCDPSession(page);
  await cdp.send("Performance.enable");
  const heap = async () => {
    const { metrics } = await cdp.send("Performance.getMetrics");
    return (metrics.find((m) => m.name === "JSHeapUsedSize")?.value ?? NaN) / 2 ** 20;
  };
  const heapS = Number(process.env.TANDEM_E2E_HEAP_S ?? 30);
  const samples = [];
  for (let t = 0; t <= heapS; t += 5) {
    await cdp.send("HeapProfiler.collectGarbage").catch(() => undefined);
    samples.push(await heap());
    if (t < heapS) await sleep(5000);
  }
  console.log(`MEASURED JS heap on the board over ${heapS} s (after GC, MiB): ${samples.map((s) => s.toFixed(2)).join(" ")}`);
  const growth = samples[samples.length - 1] - samples[0];
  if (growth < 5) pass("JS heap bounded on the board", `${samples[0].toFixed(2)} → ${samples[samples.length - 1].toFixed(2)} MiB over ${heapS} s`);
  else fail("JS heap bounded on the board", `grew ${growth.toFixed(2)} MiB over ${heapS} s`);

  // ---------------------------------------------------------------- live session (TOOL, running)
  const sessions = (await api(page, "GET", "/sessions")).json ?? [];
  const tool = sessions.find((s) => s.kind === "TOOL" && s.state === "running");
  const til = sessions.find((s) => s.kind === "TIL" && s.state === "scheduled" && s.master_agent_id);
  if (!tool) throw new Error(`no running TOOL session: ${JSON.stringify(sessions)}`);
  await page.goto(`${base}#/sessions/${tool.id}`);
  await page.waitForSelector("button.estop.big", { timeout: 10_000 });
  await sleep(1500);
  await page.screenshot({ path: join(artifacts, "session.png"), fullPage: true });
  pass("live session view of the running TOOL session", `screenshot session.png (session ${tool.id})`);

  // E-stop reaches the agent: the server relays it; the agent reports safe_stop over the live view.
  await page.click("button.estop.big");
  const status = await page.waitForFunction(() => {
    const t = document.querySelector("main")?.textContent ?? "";
    return /E-stop sent to agent|no agent of this session is online|E-stop failed|error/i.test(t) ? t : null;
  }, null, { timeout: 10_000 }).then((h) => h.jsonValue()).catch(() => "");
  if (/E-stop sent to agent/.test(status)) {
    const safe = await page.waitForFunction(() => /safe_stop/.test(document.querySelector("main")?.textContent ?? ""), null, { timeout: 10_000 }).then(() => true).catch(() => false);
    if (safe) pass("e-stop reaches the agent, which reports the safe state");
    else fail("e-stop reaches the agent, which reports the safe state", "relayed, but no safe_stop state arrived in 10 s");
  } else if (/no agent of this session is online/.test(status)) {
    pass("e-stop button answered by the server", "relay reported the session's agent offline");
    pending("agent reports the safe state after e-stop", "the home agent is not connected on this branch");
  } else fail("e-stop", `unexpected status: ${status.slice(0, 300)}`);

  // ---------------------------------------------------------------- TIL: start, stream, stop, report
  if (!til) throw new Error("no scheduled TIL session in the demo");
  await page.goto(`${base}#/sessions/${til.id}`);
  await page.waitForSelector("button.estop.big", { timeout: 10_000 });
  await page.click("text=Start");
  await sleep(1500);
  const afterStart = (await api(page, "GET", `/sessions/${til.id}`)).json;
  if (afterStart?.state === "running") {
    pass("start the TIL session", `session ${til.id} running`);
    const r0 = await page.evaluate(() => globalThis.tandemFrameStats?.redraws ?? 0);
    await sleep(4000);
    const r1 = await page.evaluate(() => globalThis.tandemFrameStats?.redraws ?? 0);
    if (r1 > r0) pass("TIL forces stream", `${r1 - r0} redraws in 4 s`);
    else pending("TIL forces stream", "no telemetry: the agents are not connected on this branch");
    await page.screenshot({ path: join(artifacts, "session-til.png"), fullPage: true });
    await page.click("text=Stop (completed)");
    await sleep(1500);
    const afterStop = (await api(page, "GET", `/sessions/${til.id}`)).json;
    if (afterStop?.state === "completed") pass("stop the TIL session");
    else fail("stop the TIL session", JSON.stringify(afterStop));
  } else fail("start the TIL session", JSON.stringify(afterStart));

  await page.goto(`${base}#/sessions/${til.id}/report`);
  await sleep(4000);
  const ident = await api(page, "GET", `/sessions/${til.id}/identification`);
  await page.screenshot({ path: join(artifacts, "report.png"), fullPage: true });
  if (ident.status === 200 && ident.json?.status === "done" && ident.json.axes?.length) {
    const table = await page.$$eval("main table", (t) => t.length);
    const plots = await page.$$eval("main canvas", (c) => c.length);
    if (table > 0 && plots > 0) pass("identification report shows the table and sweep plots", `${table} table(s), ${plots} plot(s)`);
    else fail("identification report shows the table and sweep plots", `${table} tables, ${plots} plots`);
    const rx = (await api(page, "GET", `/patients/${til.patient_id}/prescriptions`)).json ?? [];
    const proposed = rx.find((p) => p.status === "proposed");
    if (proposed) {
      await page.goto(`${base}#/patients/${til.patient_id}/prescriptions`);
      await page.click("text=Approve");
      await sleep(1500);
      const now = (await api(page, "GET", `/patients/${til.patient_id}/prescriptions`)).json ?? [];
      if (now.some((p) => p.id === proposed.id && p.status === "approved")) pass("approve the proposed prescription");
      else fail("approve the proposed prescription", JSON.stringify(now));
    } else pending("approve the prescription; tile switches to TOOL", "no proposed prescription filed");
  } else {
    const shown = await page.$eval("main", (m) => m.textContent ?? "").catch(() => "");
    if (ident.status === 200 && ident.json?.status === "failed" && shown.includes("Identification failed")) pass("report shows the identification job's failure", ident.json.error?.code ?? "");
    pending("identification report with table and sweep plots", `GET /sessions/${til.id}/identification → ${ident.status} ${ident.json?.status ?? ""} ${JSON.stringify(ident.json?.error ?? null)} (no recording without connected agents); report.png shows that state`);
    pending("approve the prescription; tile switches to TOOL", "needs the identification of a recorded TIL session");
  }
}

main().catch((e) => { console.error(e); process.exit(1); });
