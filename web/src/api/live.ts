// The live view websocket (`/api/v1/live/ws`, cookie-authenticated). Parses and validates every
// frame into a `LiveMessage`; reconnects with capped backoff. Frames that do not parse are
// counted and dropped (never thrown into the views).

import type { LiveMessage } from "./pending";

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
    case "telemetry": {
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
    case "snapshot":
      return Array.isArray(m.agents) && Array.isArray(m.safety) ? (m as unknown as LiveMessage) : null;
    default:
      return null;
  }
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
