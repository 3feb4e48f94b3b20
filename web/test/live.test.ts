import { describe, expect, it } from "vitest";
import { parseLiveMessage, reconnectDelayMs } from "../src/api/live";
import { LiveStore, channelIndex } from "../src/model/livestore";
import { agentLinkText, linkQuality } from "../src/model/format";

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

  it("marks the live identification's onsets, the newest estimate replacing the tail", () => {
    const store = new LiveStore(() => ["y"], 10);
    const frame = (data_s: number, recent: number[], onsets: number) => ({
      type: "identification" as const,
      estimate: {
        session_id: 2, samples: data_s * 1000, data_s, final: false, enough: false, half_width: 0.1, compute_ms: 1,
        axes: [{ axis: "y", m: 2, b: 55, k: 1450, ci95: null, relative_half_width: null, usable_perturbations: onsets, onsets, reliable: true, waiting: null, recent_onsets_s: recent }],
      },
    });
    store.apply(frame(10, [2.5, 5.1, 7.6], 3));
    const s = store.stream(2);
    expect(s.onsets).toEqual([2.5, 5.1, 7.6]);
    expect(s.onsetCount).toBe(3);
    // re-estimated on more data: the last onset moved by a millisecond, two more came
    store.apply(frame(15, [5.1, 7.601, 10.2, 12.7], 5));
    expect(s.onsets).toEqual([2.5, 5.1, 7.601, 10.2, 12.7]);
    expect(s.onsetCount).toBe(5);
    // an older server without recent_onsets_s: the count only
    const old = frame(20, [], 6);
    delete (old.estimate.axes[0] as { recent_onsets_s?: number[] }).recent_onsets_s;
    store.apply(old);
    expect(s.onsets).toHaveLength(5);
    expect(s.onsetCount).toBe(6);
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

describe("server live-view shapes (docs/protocol.md)", () => {
  it("telemetry channels/columns become signals with t_s from the sample index and a derived velocity", () => {
    const m = parseLiveMessage(JSON.stringify({
      type: "telemetry", session_id: 4, first_sample: 100, decimation: 10, rate_hz: 1000,
      channels: ["y_m", "fy_n"], columns: [[0, 0.001, 0.003], [1, 2, 3]],
    }));
    expect(m?.type).toBe("telemetry");
    if (m?.type !== "telemetry") return;
    expect(m.t_s).toEqual([0.1, 0.11, 0.12]);
    expect(m.signals.fy_n).toEqual([1, 2, 3]);
    const v = m.signals.vy_m_s as number[];
    expect(v[0]).toBeCloseTo(0.1, 9);
    expect(v[1]).toBeCloseTo(0.15, 9);
    expect(v[2]).toBeCloseTo(0.2, 9);
  });
  it("uses a t_s channel when present and rejects ragged columns", () => {
    const m = parseLiveMessage(JSON.stringify({
      type: "telemetry", session_id: 1, first_sample: 0, decimation: 1, rate_hz: 1000,
      channels: ["t_s", "y_m"], columns: [[5, 6], [0, 1]],
    }));
    expect(m?.type === "telemetry" && m.t_s).toEqual([5, 6]);
    expect(parseLiveMessage(JSON.stringify({
      type: "telemetry", session_id: 1, first_sample: 0, decimation: 1, rate_hz: 1000,
      channels: ["y_m", "fy_n"], columns: [[0, 1], [0]],
    }))).toBeNull();
  });
  it("maps session_state, agent_state, agent_presence and safety_event", () => {
    expect(parseLiveMessage('{"type":"session_state","session_id":3,"state":"running","detail":null}'))
      .toEqual({ type: "session_state", session_id: 3, state: "running", detail: null });
    expect(parseLiveMessage('{"type":"agent_state","agent_id":2,"session_id":3,"state":"safe_stop","detail":null}'))
      .toEqual({ type: "agent", agent_id: 2, online: true, state: "safe_stop", session_id: 3 });
    expect(parseLiveMessage('{"type":"agent_presence","agent_id":2,"online":false}'))
      .toEqual({ type: "agent", agent_id: 2, online: false, rtt_ms: null, loss_percent: null });
    const s = parseLiveMessage('{"type":"safety_event","agent_id":2,"session_id":3,"reason":"force_limit","t_s":1.5,"detail":"|f| > 40 N"}');
    expect(s?.type).toBe("safety");
    if (s?.type !== "safety") return;
    expect(s.event.id).toBeLessThan(0);
    expect(s.event.kind).toBe("force_limit");
    expect(s.event.message).toBe("|f| > 40 N");
    expect(s.event.acknowledged).toBe(false);
  });
});

describe("agent link quality (server-measured)", () => {
  const feed = (store: LiveStore, frame: object) => {
    const m = parseLiveMessage(JSON.stringify(frame));
    if (!m) throw new Error(`not parsed: ${JSON.stringify(frame)}`);
    store.apply(m);
  };
  it("parses agent_link and rejects a frame without an agent id", () => {
    expect(parseLiveMessage('{"type":"agent_link","agent_id":4,"rtt_ms":0.42,"loss_percent":0}'))
      .toEqual({ type: "agent", agent_id: 4, online: true, rtt_ms: 0.42, loss_percent: 0 });
    expect(parseLiveMessage('{"type":"agent_link","agent_id":4,"rtt_ms":null,"loss_percent":null}'))
      .toEqual({ type: "agent", agent_id: 4, online: true, rtt_ms: null, loss_percent: null });
    expect(parseLiveMessage('{"type":"agent_link","rtt_ms":3,"loss_percent":0}')).toBeNull();
  });
  it("the tile goes from link unknown to the measured quality, keeps it across agent_state, and forgets it offline", () => {
    const store = new LiveStore(() => ["y"]);
    feed(store, { type: "snapshot", agents: [{ agent_id: 4, online: true, state: null, rtt_ms: null, loss_percent: null }], sessions: [], safety: [] });
    const st = () => store.agents.get(4) ?? (() => { throw new Error("agent 4 unknown"); })();
    expect(agentLinkText("home agent", st())).toBe("home agent online · link unknown");
    feed(store, { type: "agent_link", agent_id: 4, rtt_ms: 3.25, loss_percent: 0 });
    expect(linkQuality(st().rtt_ms, st().loss_percent)).toBe("good");
    expect(agentLinkText("home agent", st())).toBe("home agent online · link good (3.3 ms, 0.0 % loss)");
    feed(store, { type: "agent_state", agent_id: 4, session_id: 7, state: "running", detail: null });
    expect(agentLinkText("home agent", st())).toBe("home agent online · link good (3.3 ms, 0.0 % loss) · running");
    feed(store, { type: "agent_link", agent_id: 4, rtt_ms: 180, loss_percent: 6.7 });
    expect(agentLinkText("home agent", st())).toBe("home agent online · link poor (180 ms, 6.7 % loss) · running");
    feed(store, { type: "agent_presence", agent_id: 4, online: false });
    expect(agentLinkText("home agent", st())).toBe("home agent OFFLINE · link unknown · running");
  });
  it("reads the figures of the snapshot", () => {
    const store = new LiveStore(() => ["y"]);
    feed(store, { type: "snapshot", agents: [{ agent_id: 5, online: true, state: null, rtt_ms: 62, loss_percent: 0 }], sessions: [], safety: [] });
    expect(agentLinkText("master agent", store.agents.get(5) ?? { online: false, rtt_ms: null, loss_percent: null, state: null }))
      .toBe("master agent online · link fair (62 ms, 0.0 % loss)");
  });
});

describe("TIL patient side", () => {
  it("keeps the slave channels the master uploads after energy, NaN when absent", () => {
    const axes = ["x", "y"];
    expect(channelIndex(axes, "slave_position", "x")).toBe(7);
    expect(channelIndex(axes, "slave_force", "y")).toBe(10);
    const store = new LiveStore(() => ["y"], 100);
    const m = parseLiveMessage(JSON.stringify({
      type: "telemetry", session_id: 3, first_sample: 0, decimation: 10, rate_hz: 100,
      channels: ["t_s", "y_m", "fy_n", "slave_y_m", "slave_fy_n"],
      columns: [[0, 0.01], [0.01, 0.02], [1, 2], [0.009, 0.018], [-0.5, -1.5]],
    }));
    if (!m) throw new Error("telemetry not parsed");
    store.apply(m);
    const s = store.stream(3);
    expect(s.ring.channels).toBe(6);
    expect(s.ring.last(channelIndex(["y"], "position", "y"))).toBe(0.02);
    expect(s.ring.last(channelIndex(["y"], "slave_position", "y"))).toBe(0.018);
    expect(s.ring.last(channelIndex(["y"], "slave_force", "y"))).toBe(-1.5);
    const tool = new LiveStore(() => ["y"], 100);
    const t = parseLiveMessage(JSON.stringify({ type: "telemetry", session_id: 4, t_s: [0], signals: { y_m: [0.1], fy_n: [1] } }));
    if (!t) throw new Error("telemetry not parsed");
    tool.apply(t);
    expect(tool.stream(4).ring.last(channelIndex(["y"], "slave_force", "y"))).toBeNaN();
  });
});
