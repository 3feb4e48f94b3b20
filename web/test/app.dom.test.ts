// @vitest-environment happy-dom
// The shell and REST-only views in a DOM: sign-in → board → patients, against a scripted
// transport answering with bodies in the server's documented shapes (captured from
// `server serve`). Checks what the UI sends and what it shows.
import { afterEach, describe, expect, it } from "vitest";
import { Api, LiveClient, type FetchLike } from "../src/api";
import { startApp } from "../src/app";
import { parseLiveMessage } from "../src/api/live";

const therapist = { id: 1, email: "t@c.ex", name: "Dr T" };
const ann = { id: 1, therapist_id: 1, name: "Ann", date_of_birth: "1950-02-03", notes: "", created_at: "2026-12-14T22:52:51.642Z" };
const task = {
  id: 1, code: "screwdriving", name: "Screwdriving (1-DOF)", dof: 1, axes: ["y"], zero_master_joint_rad: [0], zero_slave_joint_rad: [0],
  max_joint_speed_rad_s: 0.349, max_joint_accel_rad_s2: 6.54, max_hand_force_n: 40, max_excursion_m: 0.1,
};
const session = {
  id: 1, therapist_id: 1, patient_id: 1, task: "screwdriving", kind: "TIL", state: "scheduled",
  scheduled_start: "2026-12-14T23:00:00Z", scheduled_end: "2026-12-14T23:30:00Z", home_agent_id: 1, master_agent_id: 2,
  prescription_id: null, started_at: null, ended_at: null, abort_reason: null,
};
const entry = {
  session_id: 1, patient_id: 1, patient_name: "Ann", task: "screwdriving", kind: "TIL", state: "scheduled",
  scheduled_start: "2026-12-14T23:00:00Z", scheduled_end: "2026-12-14T23:30:00Z", home_agent_id: 1, master_agent_id: 2,
};
const homeAgent = { id: 1, name: "home1", role: "home", patient_id: 1, created_at: "2026-12-14T22:52:51.664Z", last_seen_at: null };

// As server/src/http/analysis.rs files it: per-axis `details` from the identification job.
const identification = {
  session_id: 1, status: "done", error: null, prescription_id: 5,
  axes: [{
    axis: "y", method: "pooled", m: 1.92, b: 55.54, k: 1454.52,
    m_ci: { lo: 1.8, hi: 2.05 }, b_ci: { lo: 52.1, hi: 58.9 }, k_ci: null, ci_level: 0.95,
    window_start_s: 0, window_end_s: 0.15, vaf_percent: 97.34, created_at: "2026-12-14T23:31:00Z",
    reliable: true, details: { n_positive: 18, n_total: 20, window_ms: 150 },
  }],
};

const safetyRecord = {
  id: 12, agent_id: 1, session_id: 1, patient_id: 1, reason: "force_limit", t_s: 4.5,
  detail: "|f| 41 N > 40 N", received_ms: Date.UTC(2026, 11, 15, 1, 0, 0), acknowledged: null,
};

function server(opts: { safety?: boolean; onEstop?: () => void } = {}) {
  const patients = [ann];
  const open = opts.safety ? [safetyRecord] : [];
  const calls: string[] = [];
  const bodies: unknown[] = [];
  const json = (status: number, body: unknown) => new Response(JSON.stringify(body), { status, headers: { "Content-Type": "application/json" } });
  const fetch: FetchLike = async (url, init) => {
    const method = init?.method ?? "GET";
    const path = url.replace(/\?.*$/, "");
    calls.push(`${method} ${path}`);
    if (init?.body) bodies.push(JSON.parse(init.body as string));
    switch (`${method} ${path}`) {
      case "POST /api/v1/auth/login": return json(200, therapist);
      case "GET /api/v1/tasks": return json(200, [task]);
      case "GET /api/v1/sessions": return json(200, [session]);
      case "GET /api/v1/schedule": return json(200, [entry]);
      case "GET /api/v1/patients": return json(200, patients);
      case "GET /api/v1/agents": return json(200, [homeAgent]);
      case "GET /api/v1/patients/1/prescriptions": return json(200, []);
      case "GET /api/v1/sessions/1": return json(200, { ...session, state: "completed" });
      case "GET /api/v1/sessions/1/identification": return json(200, identification);
      case "GET /api/v1/safety-events":
        return opts.safety ? json(200, open) : json(404, { error: { code: "not_found", message: "not found", field: null } });
      case "POST /api/v1/safety-events/12/ack": {
        if (open.length === 0) return json(409, { error: { code: "conflict", message: "already acknowledged", field: null } });
        open.splice(0);
        return json(200, { ...safetyRecord, acknowledged: { therapist_id: 1, acknowledged_ms: 2, note: null } });
      }
      case "POST /api/v1/sessions/1/estop":
        opts.onEstop?.();
        return json(200, { session_id: 1, delivered_to: [1], offline: [] });
      case "POST /api/v1/sessions": {
        const b = JSON.parse(init?.body as string) as Record<string, unknown>;
        return json(201, { ...session, ...b, id: 2 });
      }
      case "POST /api/v1/patients": {
        const b = JSON.parse(init?.body as string) as { name: string; date_of_birth: string; notes: string };
        const p = { ...ann, id: patients.length + 1, ...b };
        patients.push(p);
        return json(201, p);
      }
      default: return json(404, { error: { code: "not_found", message: "not found", field: null } });
    }
  };
  return { fetch, calls, bodies };
}

async function until<T>(f: () => T | null | undefined | false, ms = 2000): Promise<T> {
  const t0 = Date.now();
  for (;;) {
    const v = f();
    if (v) return v;
    if (Date.now() - t0 > ms) throw new Error("timed out waiting for the page");
    await new Promise((r) => setTimeout(r, 10));
  }
}

/** A live client fed by the test instead of a socket. */
class ScriptedLive extends LiveClient {
  constructor() { super(""); }
  override start(): void {}
  send(text: string): void {
    const m = parseLiveMessage(text);
    if (!m) throw new Error(`not a live message: ${text}`);
    for (const f of (this as unknown as { listeners: Set<(m: unknown) => void> }).listeners) f(m);
  }
}

afterEach(() => {
  document.body.innerHTML = "";
  sessionStorage.clear();
  location.hash = "";
});

describe("dashboard shell", () => {
  it("shows the agent's safe state when its report arrives before the e-stop's REST reply", async () => {
    // happy-dom has no 2-D canvas: the live plots draw into a context that ignores every call
    const noop = new Proxy({}, { get: (_t, k) => (k === "measureText" ? () => ({ width: 0 }) : k === "canvas" ? undefined : () => undefined) });
    HTMLCanvasElement.prototype.getContext = (() => noop) as unknown as typeof HTMLCanvasElement.prototype.getContext;
    const live = new ScriptedLive();
    const s = server({
      // the agent answers on the live socket while the POST is still in flight
      onEstop: () => live.send(JSON.stringify({ type: "agent_state", agent_id: 1, state: "safe_stop", session_id: 1 })),
    });
    sessionStorage.setItem("tandem.me", JSON.stringify(therapist));
    location.hash = "#/sessions/1";
    const mount = document.createElement("div");
    document.body.append(mount);
    startApp(mount, { api: new Api({ fetch: s.fetch }), live });
    const button = await until(() => document.querySelector<HTMLButtonElement>("button.estop.big"));
    button.click();
    await until(() => s.calls.includes("POST /api/v1/sessions/1/estop"));
    await new Promise((r) => setTimeout(r, 50)); // the REST reply handled after the live report
    const status = await until(() => document.querySelector<HTMLElement>(".estop-status"));
    expect(status.dataset.state).toBe("safe");
    expect(status.textContent).toMatch(/Agent 1 reports safe_stop/);
  });

  it("colours an agent's state: a normal stop is not an error, a safe state nobody asked for is", async () => {
    const noop = new Proxy({}, { get: (_t, k) => (k === "measureText" ? () => ({ width: 0 }) : k === "canvas" ? undefined : () => undefined) });
    HTMLCanvasElement.prototype.getContext = (() => noop) as unknown as typeof HTMLCanvasElement.prototype.getContext;
    const live = new ScriptedLive();
    const s = server({});
    sessionStorage.setItem("tandem.me", JSON.stringify(therapist));
    location.hash = "#/sessions/1";
    const mount = document.createElement("div");
    document.body.append(mount);
    startApp(mount, { api: new Api({ fetch: s.fetch }), live });
    await until(() => document.querySelector("button.estop.big"));
    await new Promise((r) => setTimeout(r, 50));
    const line = (text: RegExp) => until(() => [...document.querySelectorAll<HTMLElement>("p.status")].find((p) => text.test(p.textContent ?? "")));
    live.send(JSON.stringify({ type: "agent_state", agent_id: 1, state: "stopped", session_id: 1 }));
    expect((await line(/Agent 1: online, stopped/)).className).toBe("status ok");
    live.send(JSON.stringify({ type: "agent_state", agent_id: 1, state: "safe_stop", session_id: 1 }));
    expect((await line(/Agent 1: online, safe_stop/)).className).toBe("status error");
  });

  it("lists unacknowledged safety events; Alt+A focuses the ack button, which POSTs the ack and clears the alert", async () => {
    const s = server({ safety: true });
    sessionStorage.setItem("tandem.me", JSON.stringify(therapist));
    location.hash = "#/board";
    const mount = document.createElement("div");
    document.body.append(mount);
    startApp(mount, { api: new Api({ fetch: s.fetch }), live: null });
    const alert = await until(() => document.querySelector<HTMLElement>(".alerts .alert"));
    expect(alert.textContent).toContain("force limit");
    expect(alert.textContent).toContain("|f| 41 N > 40 N");
    expect(s.calls).toContain("GET /api/v1/safety-events");
    const badge = await until(() => document.querySelector<HTMLElement>("article.tile .alert-badge:not([hidden])"));
    expect(badge.textContent).toBe("1 alert");
    document.dispatchEvent(new KeyboardEvent("keydown", { key: "a", altKey: true, bubbles: true }));
    const btn = document.activeElement as HTMLButtonElement;
    expect(btn.classList.contains("ack")).toBe(true);
    expect(btn.getAttribute("aria-label")).toBe("Acknowledge force limit in session 1");
    btn.click();
    await until(() => document.querySelector(".alerts .alert") === null);
    expect(s.calls).toContain("POST /api/v1/safety-events/12/ack");
    expect(s.bodies.at(-1)).toEqual({});
    expect(document.querySelector<HTMLElement>(".alerts")?.hidden).toBe(true);
    await until(() => document.querySelector("article.tile .alert-badge[hidden]"));
  });

  it("signs in, shows the board tile, lists and creates patients", async () => {
    const s = server();
    const mount = document.createElement("div");
    document.body.append(mount);
    startApp(mount, { api: new Api({ fetch: s.fetch }), live: null });

    const email = await until(() => document.querySelector<HTMLInputElement>("#email"));
    expect(document.querySelector("header.top")?.hasAttribute("hidden")).toBe(true);
    email.value = "t@c.ex";
    document.querySelector<HTMLInputElement>("#password")!.value = "secret-pass-123";
    document.querySelector("form")!.dispatchEvent(new Event("submit", { cancelable: true }));

    const tile = await until(() => document.querySelector<HTMLElement>("article.tile"));
    expect(s.bodies[0]).toEqual({ email: "t@c.ex", password: "secret-pass-123" });
    expect(tile.textContent).toContain("Ann");
    expect(tile.querySelector(".phase")?.textContent).toBe("idle");
    expect(tile.textContent).toContain("No prescription yet");
    expect(document.querySelector("header.top")?.hasAttribute("hidden")).toBe(false);
    expect(document.querySelector(".who")?.textContent).toBe("Dr T");
    expect(s.calls).toContain("GET /api/v1/schedule");

    location.hash = "#/patients";
    const row = await until(() => document.querySelector("table.data tbody tr"));
    expect(row.textContent).toContain("Ann");
    expect(row.textContent).toContain("home1");
    document.querySelector<HTMLInputElement>("#p-name")!.value = "Ben";
    document.querySelector<HTMLInputElement>("#p-dob")!.value = "1961-07-08";
    document.querySelector<HTMLFormElement>("form.inline-form")!.dispatchEvent(new Event("submit", { cancelable: true }));
    await until(() => document.querySelectorAll("table.data tbody tr").length === 2);
    expect(s.bodies.at(-1)).toEqual({ name: "Ben", date_of_birth: "1961-07-08", notes: "" });
    expect(document.querySelector(".status")?.textContent).toBe("Added Ben.");
  });

  it("shows the identification table with intervals and schedules a session", async () => {
    const s = server();
    sessionStorage.setItem("tandem.me", JSON.stringify(therapist));
    location.hash = "#/sessions/1/report";
    const mount = document.createElement("div");
    document.body.append(mount);
    startApp(mount, { api: new Api({ fetch: s.fetch }), live: null });
    const row = await until(() => document.querySelector("table.data tbody tr"));
    const cells = [...row.children].map((c) => c.textContent);
    expect(cells).toEqual(["y", "pooled", "1.92 [1.80, 2.05]", "55.5 [52.1, 58.9]", "1455", "18/20 (90.0 %)", "150 ms", "97.3 %", "yes"]);
    expect(document.querySelector("caption")?.textContent).toContain("95 % confidence intervals");
    expect(document.querySelector<HTMLAnchorElement>("a[download]")?.getAttribute("href")).toBe("/api/v1/sessions/1/recording?format=csv");

    location.hash = "#/schedule";
    await until(() => document.querySelector("#s-patient option") && document.querySelector(".slot, .session-list li"));
    expect(document.querySelector(".session-list li")?.textContent).toContain("Ann");
    document.querySelector<HTMLSelectElement>("#s-kind")!.value = "TOOL";
    document.querySelector<HTMLInputElement>("#s-start")!.value = "2026-12-15T10:00";
    document.querySelector<HTMLInputElement>("#s-min")!.value = "45";
    document.querySelector<HTMLFormElement>("form.inline-form")!.dispatchEvent(new Event("submit", { cancelable: true }));
    await until(() => document.querySelector(".status")?.textContent === "Scheduled session 2.");
    const body = s.bodies.at(-1) as Record<string, unknown>;
    expect(body).toMatchObject({ patient_id: 1, task: "screwdriving", kind: "TOOL", home_agent_id: 1 });
    expect(body.master_agent_id).toBeUndefined();
    expect(new Date(body.scheduled_end as string).getTime() - new Date(body.scheduled_start as string).getTime()).toBe(45 * 60_000);
  });
});
