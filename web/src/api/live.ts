// The live view websocket (`/api/v1/live/ws`, cookie-authenticated). Parses and validates every
// frame into a `LiveMessage`; reconnects with capped backoff. Frames that do not parse are
// counted and dropped (never thrown into the views).
//
// The server's shapes (docs/protocol.md "Live view": hello, telemetry with channels/columns,
// session_state, agent_state, safety_event, agent_presence, agent_link, identification) are translated here into the
// dashboard's internal messages (src/api/pending.ts), so the store and views do not depend on
// the wire format. Velocity channels the agent does not send (`v{a}_m_s`) are derived from the
// position by differences inside the batch.

import type { AgentStatus, LiveEstimate, LiveMessage, SafetyEvent } from "./pending";

/** Parse one text frame. Returns null for anything that is not a known, well-formed message. */
export function parseLiveMessage(text: string): LiveMessage | null {
  let v: unknown;
  try {
    v = JSON.parse(text);
  } catch {
    return null;
  }
  if (typeof v !== "object" || v === null) return null;
  const m = v as Record<string, unknown>;
  switch (m.type) {
    case "hello":
      return typeof m.therapist_id === "number" ? (m as unknown as LiveMessage) : null;
    case "session_state":
      return typeof m.session_id === "number" && typeof m.state === "string"
        ? { type: "session_state", session_id: m.session_id, state: m.state, detail: typeof m.detail === "string" ? m.detail : null }
        : null;
    case "agent_state":
      return typeof m.agent_id === "number" && typeof m.state === "string"
        ? { type: "agent", agent_id: m.agent_id, online: true, state: m.state, session_id: typeof m.session_id === "number" ? m.session_id : null }
        : null;
    case "agent_presence":
      // A (re)connected or disconnected agent's link is not measured yet: figures unknown.
      return typeof m.agent_id === "number" && typeof m.online === "boolean"
        ? { type: "agent", agent_id: m.agent_id, online: m.online, rtt_ms: null, loss_percent: null }
        : null;
    case "agent_link":
      // Sent only for a connected agent; each figure null until the server measured it.
      return typeof m.agent_id === "number"
        ? { type: "agent", agent_id: m.agent_id, online: true, rtt_ms: finiteOrNull(m.rtt_ms), loss_percent: finiteOrNull(m.loss_percent) }
        : null;
    case "safety_event": {
      // Newer servers send the stored event's `id` and `patient_id` (acknowledgeable); older
      // ones neither, and those events get a local id.
      const ev = safetyEventFromServer(m.event !== undefined ? m.event : m);
      return ev ? { type: "safety", event: ev } : null;
    }
    case "safety_event_ack":
    case "safety_ack":
    case "safety_event_acknowledged": {
      // An acknowledgement made on another dashboard of the therapist.
      const id = typeof m.id === "number" ? m.id : typeof m.event_id === "number" ? m.event_id : null;
      if (id === null) return null;
      return { type: "safety", event: { id, session_id: null, agent_id: null, kind: "", message: "", at: "", acknowledged: true } };
    }
    case "telemetry": {
      if (Array.isArray(m.channels)) return telemetryFromColumns(m);
      if (typeof m.session_id !== "number" || !isNumArray(m.t_s)) return null;
      const sig = m.signals;
      if (typeof sig !== "object" || sig === null) return null;
      const n = (m.t_s as number[]).length;
      for (const a of Object.values(sig as Record<string, unknown>)) {
        if (!isNumArray(a) || (a as number[]).length !== n) return null;
      }
      return m as unknown as LiveMessage;
    }
    case "session":
      return typeof m.session === "object" && m.session !== null && typeof (m.session as { id?: unknown }).id === "number"
        ? (m as unknown as LiveMessage) : null;
    case "safety":
      return typeof m.event === "object" && m.event !== null && typeof (m.event as { id?: unknown }).id === "number"
        ? (m as unknown as LiveMessage) : null;
    case "agent":
      return typeof m.agent_id === "number" && typeof m.online === "boolean" ? (m as unknown as LiveMessage) : null;
    case "onset":
      return typeof m.session_id === "number" && typeof m.t_s === "number" ? (m as unknown as LiveMessage) : null;
    case "identification":
      return typeof m.session_id === "number" && typeof m.data_s === "number" && Array.isArray(m.axes)
        && typeof m.final === "boolean" && typeof m.enough === "boolean"
        ? { type: "identification", estimate: m as unknown as LiveEstimate } : null;
    case "snapshot":
      return snapshotFrom(m);
    default:
      return null;
  }
}

/** Safety events that arrive only live get local ids −1, −2, … (see ui/alerts.ts). */
let localEventId = 0;

/** The server's safety-event record (REST list, ack answer, live `safety_event` frame) → the
 *  dashboard's `SafetyEvent`. Without an `id` (older live frames) a local negative id is given.
 *  Null when `reason` is missing. `at` is `received_ms` when present, else now. */
export function safetyEventFromServer(raw: unknown): SafetyEvent | null {
  if (typeof raw !== "object" || raw === null) return null;
  const m = raw as Record<string, unknown>;
  const reason = typeof m.reason === "string" ? m.reason : typeof m.kind === "string" ? m.kind : null;
  if (reason === null) return null;
  const num = (v: unknown) => (typeof v === "number" ? v : null);
  const ack = m.acknowledged;
  return {
    id: typeof m.id === "number" && m.id > 0 ? m.id : --localEventId,
    session_id: num(m.session_id), agent_id: num(m.agent_id), patient_id: num(m.patient_id),
    kind: reason,
    message: typeof m.detail === "string" ? m.detail : typeof m.message === "string" ? m.message : "",
    at: typeof m.received_ms === "number" ? new Date(m.received_ms).toISOString() : typeof m.at === "string" ? m.at : new Date().toISOString(),
    // null / absent / false: open; an acknowledgement record or true: acknowledged
    acknowledged: ack !== null && ack !== undefined && ack !== false,
  };
}

/** The connect snapshot: agents' online state, running sessions, unacknowledged events. The
 *  keys are read leniently (`agents` | `presence`, `safety` | `safety_events` | `events`,
 *  `sessions` | `running_sessions` as ids or session objects). */
function snapshotFrom(m: Record<string, unknown>): LiveMessage | null {
  const agentsRaw = Array.isArray(m.agents) ? m.agents : Array.isArray(m.presence) ? m.presence : [];
  const eventsRaw = [m.safety, m.safety_events, m.events, m.unacknowledged].find(Array.isArray) as unknown[] | undefined ?? [];
  const sessionsRaw = [m.running_sessions, m.sessions].find(Array.isArray) as unknown[] | undefined ?? [];
  if (!Array.isArray(m.agents) && !Array.isArray(m.presence) && eventsRaw.length === 0 && sessionsRaw.length === 0 &&
    ![m.safety, m.safety_events, m.events, m.sessions, m.running_sessions].some(Array.isArray)) return null;
  const agents: AgentStatus[] = [];
  for (const a of agentsRaw as unknown[]) {
    if (typeof a !== "object" || a === null) continue;
    const r = a as Record<string, unknown>;
    const id = typeof r.agent_id === "number" ? r.agent_id : typeof r.id === "number" ? r.id : null;
    if (id === null) continue;
    agents.push({
      agent_id: id, online: r.online !== false,
      rtt_ms: finiteOrNull(r.rtt_ms),
      loss_percent: finiteOrNull(r.loss_percent),
      state: typeof r.state === "string" ? r.state : null,
    });
  }
  const safety = eventsRaw.map(safetyEventFromServer).filter((e): e is SafetyEvent => e !== null);
  const running_session_ids = sessionsRaw.flatMap((s) => typeof s === "number" ? [s]
    : typeof s === "object" && s !== null && typeof (s as { session_id?: unknown }).session_id === "number" ? [(s as { session_id: number }).session_id]
      : typeof s === "object" && s !== null && typeof (s as { id?: unknown }).id === "number" ? [(s as { id: number }).id] : []);
  return { type: "snapshot", agents, safety, running_session_ids };
}

/** The server's telemetry frame → `LiveTelemetry`: `t_s` from the `t_s` channel, else from the
 *  sample index; `v{a}_m_s` derived from `{a}_m` when absent. */
function telemetryFromColumns(m: Record<string, unknown>): LiveMessage | null {
  const { session_id, channels, columns, first_sample, decimation, rate_hz } = m;
  if (typeof session_id !== "number" || !Array.isArray(channels) || !Array.isArray(columns)) return null;
  if (channels.length !== columns.length || !channels.every((c) => typeof c === "string")) return null;
  if (!columns.every(isNumArray)) return null;
  const cols = columns as number[][];
  const n = cols[0]?.length ?? 0;
  if (!cols.every((c) => c.length === n)) return null;
  const names = channels as string[];
  let t: number[];
  const ti = names.indexOf("t_s");
  if (ti >= 0) t = cols[ti] as number[];
  else {
    if (typeof first_sample !== "number" || typeof decimation !== "number" || typeof rate_hz !== "number" || !(rate_hz > 0)) return null;
    t = Array.from({ length: n }, (_, i) => (first_sample + i * decimation) / rate_hz);
  }
  const signals: Record<string, number[]> = {};
  names.forEach((name, i) => { if (i !== ti) signals[name] = cols[i] as number[]; });
  for (const name of names) {
    const axis = /^([a-z])_m$/.exec(name)?.[1];
    if (!axis || signals[`v${axis}_m_s`]) continue;
    signals[`v${axis}_m_s`] = differentiate(t, signals[name] as number[]);
  }
  return { type: "telemetry", session_id, t_s: t, signals };
}

/** dy/dt by central differences (one-sided at the ends); 0 for a single sample. */
export function differentiate(t: readonly number[], y: readonly number[]): number[] {
  const n = y.length;
  const out = new Array<number>(n).fill(0);
  for (let i = 0; i < n; i++) {
    const a = Math.max(0, i - 1), b = Math.min(n - 1, i + 1);
    const dt = (t[b] as number) - (t[a] as number);
    out[i] = b > a && dt > 0 ? ((y[b] as number) - (y[a] as number)) / dt : 0;
  }
  return out;
}

function finiteOrNull(v: unknown): number | null {
  return typeof v === "number" && Number.isFinite(v) ? v : null;
}

function isNumArray(a: unknown): boolean {
  return Array.isArray(a) && a.every((x) => typeof x === "number");
}

export type LiveState = "connecting" | "open" | "closed";

/** Backoff before reconnect attempt `n` (0-based): 0.5 s doubling, capped at 10 s. */
export function reconnectDelayMs(n: number): number {
  return Math.min(10_000, 500 * 2 ** Math.min(n, 5));
}

export class LiveClient {
  private ws: WebSocket | null = null;
  private attempts = 0;
  private stopped = false;
  private timer: ReturnType<typeof setTimeout> | null = null;
  private readonly listeners = new Set<(m: LiveMessage) => void>();
  private readonly stateListeners = new Set<(s: LiveState) => void>();
  dropped = 0;
  state: LiveState = "closed";

  constructor(private readonly url: string) {}

  static forLocation(path = "/api/v1/live/ws"): LiveClient {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    return new LiveClient(`${proto}//${location.host}${path}`);
  }

  on(f: (m: LiveMessage) => void): () => void {
    this.listeners.add(f);
    return () => this.listeners.delete(f);
  }
  onState(f: (s: LiveState) => void): () => void {
    this.stateListeners.add(f);
    return () => this.stateListeners.delete(f);
  }

  start(): void {
    this.stopped = false;
    this.connect();
  }

  stop(): void {
    this.stopped = true;
    if (this.timer) clearTimeout(this.timer);
    this.ws?.close();
    this.ws = null;
    this.setState("closed");
  }

  private setState(s: LiveState): void {
    this.state = s;
    for (const f of this.stateListeners) f(s);
  }

  private connect(): void {
    this.setState("connecting");
    const ws = new WebSocket(this.url);
    this.ws = ws;
    ws.onopen = () => {
      this.attempts = 0;
      this.setState("open");
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data !== "string") return;
      const m = parseLiveMessage(ev.data);
      if (!m) {
        this.dropped++;
        return;
      }
      for (const f of this.listeners) f(m);
    };
    ws.onclose = () => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.setState("closed");
      if (this.stopped) return;
      this.timer = setTimeout(() => this.connect(), reconnectDelayMs(this.attempts++));
    };
  }
}
