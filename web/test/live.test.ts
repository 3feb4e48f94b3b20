import { describe, expect, it } from "vitest";
import { parseLiveMessage, reconnectDelayMs } from "../src/api/live";
import { LiveStore, channelIndex } from "../src/model/livestore";

describe("parseLiveMessage", () => {
  it("accepts well-formed messages of every type", () => {
    const ok = [
      { type: "telemetry", session_id: 1, t_s: [0, 0.01], signals: { y_m: [0, 0.001], fy_n: [1, 2] } },
      { type: "session", session: { id: 1 } },
      { type: "safety", event: { id: 9, acknowledged: false } },
      { type: "agent", agent_id: 2, online: true, rtt_ms: 12, loss_percent: 0, state: "running" },
      { type: "onset", session_id: 1, t_s: 3.2 },
      { type: "snapshot", agents: [], safety: [] },
    ];
    for (const m of ok) expect(parseLiveMessage(JSON.stringify(m))?.type).toBe(m.type);
  });

  it("rejects malformed frames instead of throwing", () => {
    for (const bad of ["not json", "null", "[]", '{"type":"telemetry","session_id":1,"t_s":[0,1],"signals":{"y_m":[0]}}',
      '{"type":"telemetry","session_id":"1","t_s":[],"signals":{}}', '{"type":"agent","agent_id":2}', '{"type":"unknown"}']) {
      expect(parseLiveMessage(bad)).toBeNull();
    }
  });

  it("backs off 0.5 s doubling up to 10 s", () => {
    expect([0, 1, 2, 3, 4, 5, 6, 50].map(reconnectDelayMs)).toEqual([500, 1000, 2000, 4000, 8000, 10000, 10000, 10000]);
  });
});

describe("LiveStore", () => {
  const axes = ["x", "y"];
  it("lays out per-axis position, velocity, force and energy", () => {
    expect(channelIndex(axes, "position", "x")).toBe(0);
    expect(channelIndex(axes, "force", "y")).toBe(5);
    expect(channelIndex(axes, "energy")).toBe(6);
    expect(() => channelIndex(axes, "force", "z")).toThrow(RangeError);
  });

  it("ingests telemetry into the session ring and integrates F·v when no energy is sent", () => {
    const store = new LiveStore(() => ["y"], 100);
    // F = 2 N, v = 0.5 m/s for 1 s: 1 J
    const t = Array.from({ length: 101 }, (_, i) => i / 100);
    store.apply({ type: "telemetry", session_id: 4, t_s: t, signals: { y_m: t.map((x) => 0.5 * x), vy_m_s: t.map(() => 0.5), fy_n: t.map(() => 2) } });
    const s = store.stream(4);
    expect(s.received).toBe(101);
    expect(s.ring.length).toBe(100);
    expect(s.ring.last(channelIndex(["y"], "position", "y"))).toBeCloseTo(0.5, 12);
    expect(s.ring.last(channelIndex(["y"], "energy"))).toBeCloseTo(1, 12);
  });

  it("prefers the server's energy signal when present and records onsets", () => {
    const store = new LiveStore(() => ["y"], 10);
    store.apply({ type: "telemetry", session_id: 1, t_s: [0, 1], signals: { y_m: [0, 0], vy_m_s: [1, 1], fy_n: [1, 1], energy_j: [0.25, 0.75] } });
    store.apply({ type: "onset", session_id: 1, t_s: 0.5 });
    const s = store.stream(1);
    expect(s.ring.last(channelIndex(["y"], "energy"))).toBe(0.75);
    expect(s.onsets).toEqual([0.5]);
  });

  it("keeps unacknowledged safety events as alerts and agent states from snapshots and updates", () => {
    const store = new LiveStore(() => ["y"]);
    const seen: string[] = [];
    store.subscribe((m) => seen.push(m.type));
    const ev = { id: 3, session_id: 1, agent_id: 2, kind: "force_limit", message: "hand force 41 N > 40 N", at: "2026-12-14T22:00:00Z", acknowledged: false };
    store.apply({ type: "snapshot", agents: [{ agent_id: 2, online: true, rtt_ms: 8, loss_percent: 0, state: "running" }], safety: [ev] });
    expect(store.alerts.has(3)).toBe(true);
    store.apply({ type: "agent", agent_id: 2, online: false, rtt_ms: null, loss_percent: null, state: "safe" });
    expect(store.agents.get(2)).toMatchObject({ online: false, state: "safe" });
    store.apply({ type: "safety", event: { ...ev, acknowledged: true } });
    expect(store.alerts.size).toBe(0);
    expect(seen).toEqual(["snapshot", "agent", "safety"]);
  });
});

describe("LiveStore axes", () => {
  it("takes a known session's task axes, else reads them off the telemetry's force signals", async () => {
    const { axesFromSignals } = await import("../src/model/livestore");
    expect(axesFromSignals({ x_m: [], fx_n: [], fy_n: [], vy_m_s: [] })).toEqual(["x", "y"]);
    expect(axesFromSignals({ energy_j: [] })).toEqual(["y"]);
    const known = new LiveStore((id) => (id === 1 ? ["y"] : null), 10);
    known.apply({ type: "telemetry", session_id: 1, t_s: [0], signals: { fx_n: [1], fy_n: [2] } });
    known.apply({ type: "telemetry", session_id: 2, t_s: [0], signals: { fx_n: [1], fy_n: [2] } });
    expect(known.stream(1).axes).toEqual(["y"]);
    expect(known.stream(2).axes).toEqual(["x", "y"]);
    expect(known.stream(2).ring.last(channelIndex(["x", "y"], "force", "y"))).toBe(2);
  });
});
