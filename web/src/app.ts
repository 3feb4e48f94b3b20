// Application shell: the shared context (API client, live store), hash routes, the header with
// navigation and the always-visible e-stop. Views are functions (ctx, root, params) → cleanup.

import { Api, ApiError, LiveClient, type Session, type Task, type Therapist } from "./api";
import { LiveStore } from "./model/livestore";
import { detachAllLive } from "./ui/plot";
import { clear, errorText, h } from "./ui/dom";
import { alertsBar, loadAlerts } from "./ui/alerts";

export interface Ctx {
  api: Api;
  live: LiveClient;
  store: LiveStore;
  tasks: Map<string, Task>;
  /** Sessions known to the app (from REST, updated by live session messages). */
  sessions: Map<number, Session>;
  me: Therapist | null;
  navigate(hash: string): void;
  /** Axes of a session's task ("y" or "x","y"); null while the session is unknown. */
  axesOf(sessionId: number): readonly string[] | null;
  refreshSessions(): Promise<void>;
}

export type View = (ctx: Ctx, root: HTMLElement, params: string[]) => (() => void) | void;

interface Route { pattern: RegExp; view: () => Promise<View>; title: string; nav?: string }

const routes: Route[] = [
  { pattern: /^\/signin$/, view: async () => (await import("./views/signin")).signinView, title: "Sign in" },
  { pattern: /^\/(?:board)?$/, view: async () => (await import("./views/board")).boardView, title: "Board", nav: "board" },
  { pattern: /^\/patients$/, view: async () => (await import("./views/patients")).patientsView, title: "Patients", nav: "patients" },
  { pattern: /^\/schedule$/, view: async () => (await import("./views/schedule")).scheduleView, title: "Schedule", nav: "schedule" },
  { pattern: /^\/sessions\/(\d+)$/, view: async () => (await import("./views/session")).sessionView, title: "Live session" },
  { pattern: /^\/sessions\/(\d+)\/report$/, view: async () => (await import("./views/report")).reportView, title: "Identification report" },
  { pattern: /^\/patients\/(\d+)$/, view: async () => (await import("./views/patient")).patientView, title: "Patient" },
  { pattern: /^\/patients\/(\d+)\/prescriptions$/, view: async () => (await import("./views/prescription")).prescriptionView, title: "Prescription" },
  { pattern: /^\/workbench$/, view: async () => (await import("./views/workbench")).workbenchView, title: "Stability workbench", nav: "workbench" },
];

export interface AppOptions {
  /** The REST client (default: same-origin /api/v1). */
  api?: Api;
  /** The live client; null runs without the live view (tests of REST-only flows). */
  live?: LiveClient | null;
}

export function startApp(mount: HTMLElement, opts: AppOptions = {}): Ctx {
  const sessions = new Map<number, Session>();
  const tasks = new Map<string, Task>();
  let cleanup: (() => void) | void;
  const axesOf = (id: number): readonly string[] | null => {
    const s = sessions.get(id);
    return (s && tasks.get(s.task)?.axes) ?? null;
  };
  const store = new LiveStore(axesOf, 1000);
  const live = opts.live === undefined ? LiveClient.forLocation() : opts.live ?? new LiveClient("");
  const liveEnabled = opts.live !== null;
  const ctx: Ctx = {
    api: opts.api ?? new Api({ onUnauthenticated: () => signedOut() }),
    live,
    store,
    tasks,
    sessions,
    me: null,
    navigate: (hash) => { location.hash = hash; },
    axesOf,
    refreshSessions: async () => {
      for (const s of await ctx.api.sessions()) sessions.set(s.id, s);
    },
  };
  live.on((m) => {
    if (m.type === "session_state") {
      // The live view says only which state; fetch the session for the views.
      void ctx.api.session(m.session_id).then((s) => {
        sessions.set(s.id, s);
        store.apply({ type: "session", session: s });
      }).catch(() => undefined);
      return;
    }
    if (m.type === "session") sessions.set(m.session.id, m.session);
    store.apply(m);
  });

  const main = h("main", { id: "main", tabindex: "-1" });
  const linkDot = h("span", { class: "link-dot", title: "live connection", "aria-label": "live connection closed" });
  live.onState((s) => {
    linkDot.className = `link-dot ${s}`;
    linkDot.setAttribute("aria-label", `live connection ${s}`);
  });
  const who = h("span", { class: "who" });
  const nav = h("nav", { "aria-label": "main" },
    h("a", { href: "#/board", "data-nav": "board" }, "Board"),
    h("a", { href: "#/patients", "data-nav": "patients" }, "Patients"),
    h("a", { href: "#/schedule", "data-nav": "schedule" }, "Schedule"),
    h("a", { href: "#/workbench", "data-nav": "workbench" }, "Stability"),
  );
  const estop = h("button", { class: "estop", type: "button", title: "Emergency stop every running session (Alt+E)", "aria-keyshortcuts": "Alt+E" }, "E-STOP");
  const estopMsg = h("span", { class: "estop-msg", role: "status", "aria-live": "assertive" });
  const signout = h("button", { type: "button", class: "secondary" }, "Sign out");
  const header = h("header", { class: "top" }, h("strong", { class: "brand" }, "Tandem"), nav, linkDot, who, estopMsg, estop, signout);
  const alerts = alertsBar(ctx) as HTMLElement & { render(): void };
  mount.append(header, alerts, main);

  const estopAll = async () => {
    estop.disabled = true;
    try {
      await ctx.refreshSessions();
      const running = [...sessions.values()].filter((s) => s.state === "running");
      const results = await Promise.allSettled(running.map((s) => ctx.api.estop(s.id)));
      const failed = results.filter((r) => r.status === "rejected").length;
      estopMsg.textContent = running.length === 0 ? "No running session." :
        failed ? `E-stop failed for ${failed} of ${running.length} session(s): ${errorText((results.find((r) => r.status === "rejected") as PromiseRejectedResult).reason)}`
          : `E-stop sent to ${running.length} session(s).`;
    } catch (e) {
      estopMsg.textContent = `E-stop failed: ${errorText(e)}`;
    } finally {
      estop.disabled = false;
    }
  };
  estop.addEventListener("click", () => void estopAll());
  document.addEventListener("keydown", (ev) => {
    if (ev.altKey && (ev.key === "e" || ev.key === "E") && ctx.me) {
      ev.preventDefault();
      void estopAll();
    }
  });
  signout.addEventListener("click", async () => {
    try { await ctx.api.logout(); } catch { /* signed out anyway */ }
    signedOut();
  });

  function signedOut(): void {
    ctx.me = null;
    sessionStorage.removeItem("tandem.me");
    live.stop();
    ctx.store.alerts.clear();
    alerts.render();
    header.hidden = true;
    if (!location.hash.startsWith("#/signin")) location.hash = "#/signin";
  }

  async function signedIn(me: Therapist): Promise<void> {
    ctx.me = me;
    sessionStorage.setItem("tandem.me", JSON.stringify(me));
    who.textContent = me.name;
    header.hidden = false;
    for (const t of await ctx.api.tasks()) tasks.set(t.code, t);
    await ctx.refreshSessions();
    await loadAlerts(ctx);
    alerts.render();
    if (liveEnabled && live.state === "closed") live.start();
  }
  (ctx as Ctx & { signedIn?: typeof signedIn }).signedIn = signedIn;

  async function route(): Promise<void> {
    const path = location.hash.replace(/^#/, "") || "/board";
    const r = routes.find((x) => x.pattern.test(path));
    if (cleanup) cleanup();
    cleanup = undefined;
    detachAllLive();
    clear(main);
    if (!r) {
      for (const a of nav.querySelectorAll("a")) a.setAttribute("aria-current", "false");
      document.title = "Not found · Tandem";
      main.append(h("h1", {}, "Not found"), h("p", {}, h("a", { href: "#/board" }, "Back to the board")));
      return;
    }
    if (!ctx.me && !path.startsWith("/signin")) {
      location.hash = "#/signin";
      return;
    }
    document.title = `${r.title} · Tandem`;
    for (const a of nav.querySelectorAll("a")) a.setAttribute("aria-current", a.dataset.nav === r.nav ? "page" : "false");
    const params = (r.pattern.exec(path) ?? []).slice(1);
    try {
      const view = await r.view();
      cleanup = view(ctx, main, params);
      main.focus({ preventScroll: true });
    } catch (e) {
      main.append(h("p", { class: "status error" }, errorText(e)));
    }
  }

  window.addEventListener("hashchange", () => void route());
  header.hidden = true;
  void (async () => {
    const saved = sessionStorage.getItem("tandem.me");
    if (saved) {
      try {
        await signedIn(JSON.parse(saved) as Therapist);
      } catch (e) {
        if (!(e instanceof ApiError && e.status === 401)) console.error(e);
        ctx.me = null;
      }
    }
    await route();
  })();
  (ctx as Ctx & { signedOut?: () => void }).signedOut = signedOut;
  return ctx;
}

export function signedInHook(ctx: Ctx): (me: Therapist) => Promise<void> {
  const f = (ctx as Ctx & { signedIn?: (me: Therapist) => Promise<void> }).signedIn;
  if (!f) throw new Error("app not started");
  return f;
}
