// What the dashboard knows live, built from live-view messages: per session a fixed ring buffer
// of position, velocity, force (per axis), absorbed energy and a TIL session's patient side; agent link states; safety events
// awaiting acknowledgement; detected perturbation onsets. Pure (no DOM), so it is unit-tested.

import { ENERGY_SIGNAL, signalName, type AgentStatus, type LiveMessage, type SafetyEvent } from "../api/pending";
import type { Session } from "../api/types";
import { EnergyIntegrator } from "./decimate";
import { RingSeries } from "./ring";

export type ChannelKind = "position" | "velocity" | "force" | "energy" | "slave_position" | "slave_force";

/** Channel layout of a session's ring: for each axis [pos, vel, force], then energy, then for
 *  each axis the patient (slave) side a TIL master uploads [slave pos, slave force] (NaN in TOOL). */
export function channelIndex(axes: readonly string[], kind: ChannelKind, axis?: string): number {
  if (kind === "energy") return axes.length * 3;
  const a = axes.indexOf(axis ?? "");
  if (a < 0) throw new RangeError(`unknown axis ${String(axis)}`);
  if (kind === "slave_position" || kind === "slave_force") return axes.length * 3 + 1 + a * 2 + (kind === "slave_position" ? 0 : 1);
  return a * 3 + (kind === "position" ? 0 : kind === "velocity" ? 1 : 2);
}

/** Ring channels of a session with `axes`: see `channelIndex`. */
export function channelCount(axes: readonly string[]): number {
  return axes.length * 5 + 1;
}

/** Task axes present in a telemetry message, from its force signals (`fx_n`, `fy_n`), sorted. */
export function axesFromSignals(signals: Record<string, unknown>): string[] {
  const axes = Object.keys(signals).flatMap((k) => /^f([a-z]+)_n$/.exec(k)?.[1] ?? []);
  return axes.length ? axes.sort() : ["y"];
}

export class SessionStream {
  readonly ring: RingSeries;
  readonly onsets: number[] = [];
  private readonly energy = new EnergyIntegrator();
  private readonly row: Float64Array;
  received = 0;

  constructor(readonly axes: readonly string[], capacity: number, private readonly maxOnsets = 200) {
    this.ring = new RingSeries(capacity, channelCount(axes));
    this.row = new Float64Array(channelCount(axes));
  }

  ingest(t: number[], signals: Record<string, number[]>): void {
    const names = this.axes.flatMap((a) => [signalName("position", a), signalName("velocity", a), signalName("force", a)]);
    const cols = names.map((n) => signals[n]);
    const slave = this.axes.flatMap((a) => [signals[`slave_${a}_m`], signals[`slave_f${a}_n`]]);
    const e = signals[ENERGY_SIGNAL];
    const ei = cols.length;
    for (let i = 0; i < t.length; i++) {
      let p = 0;
      for (let c = 0; c < cols.length; c++) this.row[c] = cols[c]?.[i] ?? NaN;
      for (let a = 0; a < this.axes.length; a++) p += (this.row[a * 3 + 1] as number) * (this.row[a * 3 + 2] as number);
      const ti = t[i] as number;
      this.row[ei] = e ? (e[i] as number) : this.energy.add(ti, p);
      for (let c = 0; c < slave.length; c++) this.row[ei + 1 + c] = slave[c]?.[i] ?? NaN;
      this.ring.push(ti, this.row);
    }
    this.received += t.length;
  }

  addOnset(t: number): void {
    this.onsets.push(t);
    if (this.onsets.length > this.maxOnsets) this.onsets.shift();
  }

  /** Onsets detected so far (the live identification's count; ≥ the marked ones). */
  onsetCount = 0;

  /** The live identification's latest onsets (`recent_onsets_s` of every axis, s of data) and
   *  its count. Each estimate is re-run on the whole recording, so it is authoritative from its
   *  oldest onset on: marks from there are replaced, older ones kept. */
  mergeOnsets(recent: readonly number[], total: number): void {
    const fresh = [...recent].filter(Number.isFinite).sort((a, b) => a - b);
    if (fresh.length) {
      const from = fresh[0] as number;
      let keep = this.onsets.length;
      while (keep > 0 && (this.onsets[keep - 1] as number) >= from - 1e-9) keep--;
      this.onsets.splice(keep, this.onsets.length - keep, ...fresh.filter((t, i) => i === 0 || t !== fresh[i - 1]));
      if (this.onsets.length > this.maxOnsets) this.onsets.splice(0, this.onsets.length - this.maxOnsets);
    }
    this.onsetCount = Math.max(total, this.onsets.length);
  }
}

export class LiveStore {
  readonly streams = new Map<number, SessionStream>();
  readonly sessions = new Map<number, Session>();
  readonly agents = new Map<number, AgentStatus>();
  /** Unacknowledged safety events by id. */
  readonly alerts = new Map<number, SafetyEvent>();
  private readonly listeners = new Set<(m: LiveMessage) => void>();

  /** `axesOf(session_id)` gives the task axes of a session (from GET /tasks + the session), or
   *  null when the session is not known yet (then the axes are read off the telemetry). */
  constructor(private readonly axesOf: (sessionId: number) => readonly string[] | null, private readonly capacity = 1000) {}

  /** The session's stream, created on first use with the session's axes (`fallback` when the
   *  session is unknown). */
  stream(sessionId: number, fallback: readonly string[] = ["y"]): SessionStream {
    let s = this.streams.get(sessionId);
    if (!s) {
      s = new SessionStream(this.axesOf(sessionId) ?? fallback, this.capacity);
      this.streams.set(sessionId, s);
    }
    return s;
  }

  subscribe(f: (m: LiveMessage) => void): () => void {
    this.listeners.add(f);
    return () => this.listeners.delete(f);
  }

  apply(m: LiveMessage): void {
    switch (m.type) {
      case "telemetry":
        this.stream(m.session_id, axesFromSignals(m.signals)).ingest(m.t_s, m.signals);
        break;
      case "session":
        this.sessions.set(m.session.id, m.session);
        if (m.session.state === "running" && !this.streams.has(m.session.id)) this.stream(m.session.id);
        break;
      case "safety":
        if (!m.event.acknowledged) this.alerts.set(m.event.id, m.event);
        else this.alerts.delete(m.event.id);
        break;
      case "agent":
        {
          // agent_state and agent_presence each carry part of the status: merge.
          const prev = this.agents.get(m.agent_id);
          this.agents.set(m.agent_id, {
            agent_id: m.agent_id, online: m.online,
            rtt_ms: m.rtt_ms !== undefined ? m.rtt_ms : prev?.rtt_ms ?? null,
            loss_percent: m.loss_percent !== undefined ? m.loss_percent : prev?.loss_percent ?? null,
            state: m.state !== undefined ? m.state : prev?.state ?? null,
          });
        }
        break;
      case "onset":
        this.stream(m.session_id).addOnset(m.t_s);
        break;
      case "identification":
        this.stream(m.estimate.session_id).mergeOnsets(
          m.estimate.axes.flatMap((a) => Array.isArray(a.recent_onsets_s) ? a.recent_onsets_s.filter((t) => typeof t === "number") : []),
          Math.max(0, ...m.estimate.axes.map((a) => (typeof a.onsets === "number" ? a.onsets : 0))));
        break;
      case "snapshot":
        for (const a of m.agents) this.agents.set(a.agent_id, a);
        for (const e of m.safety) if (!e.acknowledged) this.alerts.set(e.id, e);
        break;
    }
    if (m.type !== "telemetry") for (const f of this.listeners) f(m);
  }

  acknowledged(id: number): void {
    this.alerts.delete(id);
  }
}
