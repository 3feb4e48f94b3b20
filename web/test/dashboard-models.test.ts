// Pure logic added for issue 6: the server's safety-event records and the connect snapshot, the
// ack outcome, the identification report model, the TOOL validation model and the stability
// curve series.
import { describe, expect, it } from "vitest";
import { ApiError } from "../src/api";
import { parseLiveMessage, safetyEventFromServer } from "../src/api/live";
import { LiveStore } from "../src/model/livestore";
import { reportRows, sweeps } from "../src/model/report";
import { curveSeries } from "../src/model/stabilitycase";
import { validationAxes } from "../src/model/validation";
import { ackOutcome, sortAlerts } from "../src/ui/alerts";

const record = {
  id: 12, agent_id: 3, session_id: 7, patient_id: 2, reason: "force_limit", t_s: 4.5,
  detail: "|f| 41 N > 40 N", received_ms: Date.UTC(2026, 11, 15, 1, 0, 0), acknowledged: null,
};

describe("safety events", () => {
  it("maps the server's record, open or acknowledged", () => {
    expect(safetyEventFromServer(record)).toEqual({
      id: 12, session_id: 7, agent_id: 3, patient_id: 2, kind: "force_limit", message: "|f| 41 N > 40 N",
      at: "2026-12-15T01:00:00.000Z", acknowledged: false,
    });
    const acked = safetyEventFromServer({ ...record, acknowledged: { therapist_id: 1, acknowledged_ms: 1, note: null } });
    expect(acked?.acknowledged).toBe(true);
    expect(safetyEventFromServer({ id: 1 })).toBeNull();
    expect(safetyEventFromServer("x")).toBeNull();
  });

  it("keeps the server id of live safety_event frames that carry one, a local one otherwise", () => {
    const withId = parseLiveMessage(JSON.stringify({ type: "safety_event", ...record }));
    expect(withId?.type === "safety" && withId.event.id).toBe(12);
    expect(withId?.type === "safety" && withId.event.patient_id).toBe(2);
    const old = parseLiveMessage(JSON.stringify({ type: "safety_event", agent_id: 3, session_id: 7, reason: "e_stop_remote", t_s: 1, detail: "" }));
    expect(old?.type === "safety" && old.event.id).toBeLessThan(0);
  });

  it("reads the connect snapshot leniently and fills the store", () => {
    const m = parseLiveMessage(JSON.stringify({
      type: "snapshot", agents: [{ agent_id: 3, name: "home-1", role: "home", patient_id: 2, online: true, last_seen_ms: 1, state: "running", state_session_id: 7, state_detail: null }, { id: 4, online: false }],
      sessions: [{ session_id: 7, patient_id: 2, kind: "TOOL", state: "running", started_ms: 1, home_agent_id: 3, master_agent_id: null }, 9], safety: [record, { ...record, id: 13, acknowledged: { therapist_id: 1, acknowledged_ms: 2, note: "ok" } }],
    }));
    expect(m?.type).toBe("snapshot");
    if (m?.type !== "snapshot") return;
    expect(m.running_session_ids).toEqual([7, 9]);
    const store = new LiveStore(() => ["y"]);
    store.apply(m);
    expect([...store.alerts.keys()]).toEqual([12]);
    expect(store.agents.get(3)?.state).toBe("running");
    expect(store.agents.get(4)?.online).toBe(false);
    expect(parseLiveMessage('{"type":"snapshot"}')).toBeNull();
  });

  it("an acknowledgement from elsewhere clears the alert", () => {
    const store = new LiveStore(() => ["y"]);
    store.apply({ type: "safety", event: safetyEventFromServer(record)! });
    const ack = parseLiveMessage('{"type":"safety_event_ack","id":12,"therapist_id":1,"acknowledged_ms":5,"note":null}');
    expect(ack).not.toBeNull();
    store.apply(ack!);
    expect(store.alerts.size).toBe(0);
  });

  it("decides what an ack attempt means and lists oldest first", () => {
    expect(ackOutcome(12, null)).toBe("cleared");
    expect(ackOutcome(12, new ApiError(409, "conflict", "already acknowledged", null))).toBe("cleared");
    expect(ackOutcome(12, new ApiError(404, "not_found", "", null))).toBe("local");
    expect(ackOutcome(-1, null)).toBe("local");
    expect(ackOutcome(12, new ApiError(500, "internal", "", null))).toBe("error");
    const a = safetyEventFromServer(record)!, b = { ...a, id: 13, at: "2026-12-15T02:00:00.000Z" };
    expect(sortAlerts([b, a]).map((e) => e.id)).toEqual([12, 13]);
  });
});

describe("identification report model", () => {
  const axis = (method: string, details: unknown) => ({
    axis: "y", method, m: 1.9, b: 55, k: 1450, m_ci: null, b_ci: null, k_ci: null, ci_level: 0.95,
    window_start_s: 1, window_end_s: 1.2, vaf_percent: 97, created_at: "", reliable: true, details,
  });
  const ident = {
    session_id: 2,
    axes: [
      axis("thesis", {
        window_ms: 140, n_positive: 17, n_total: 20, selected_window_ms: 140,
        sweep: [
          { window_ms: 160, n_fitted: 20, n_positive: 15, mean_vaf: 96.1, mean_m: 2.0, mean_b: 54, mean_k: 1400 },
          { window_ms: 140, n_fitted: 20, n_positive: 17, mean_vaf: 97.2, mean_m: 1.95, mean_b: 55, mean_k: 1440 },
          { window_ms: 100, n_fitted: 20, n_positive: 0, mean_vaf: null, mean_m: null, mean_b: null, mean_k: null },
        ],
      }),
      axis("pooled", { window_ms: 150, n_positive: 18, n_total: 20 }),
    ],
  };

  it("takes the positive fraction and T_w from the job's details", () => {
    const rows = reportRows(ident.axes);
    expect(rows.map((r) => [r.method, r.n_positive, r.n_total, r.window_ms])).toEqual([["pooled", 18, 20, 150], ["thesis", 17, 20, 140]]);
  });

  it("builds the window sweep sorted by window, NaN means as gaps, with the selected window", () => {
    const [s] = sweeps(ident);
    expect(s?.axis).toBe("y");
    expect(s?.selected_ms).toBe(140);
    expect(s?.points.map((p) => [p.window_ms, p.count, p.n_total, p.vaf_percent])).toEqual([[100, 0, 20, null], [140, 17, 20, 97.2], [160, 15, 20, 96.1]]);
    expect(sweeps({ axes: [axis("pooled", {})] })).toEqual([]);
  });
});

describe("TOOL validation model", () => {
  const v = {
    session_id: 1, dof: 1, prescription_id: 3, impedance: [{ axis: "y", m: 3.89, b: 160.14, k: 3467.36 }],
    t_s: [0, 0.01, 0.02], axes: [{ axis: "y", actual_m: [0, 0.001, 0.002], model_m: [0, 0.0011, 0.0019], error_m: { rms: 0.0001, max: 0.00012 } }],
  };
  it("converts to millimetres with the axis's impedance", () => {
    const [a] = validationAxes(v);
    expect(a?.actual_mm[2]).toBeCloseTo(2, 12);
    expect(a?.model_mm[1]).toBeCloseTo(1.1, 12);
    expect(a?.rms_mm).toBeCloseTo(0.1, 12);
    expect(a?.impedance).toEqual({ m: 3.89, b: 160.14, k: 3467.36 });
  });
  it("refuses arrays whose length differs from t_s, naming the axis", () => {
    expect(() => validationAxes({ ...v, axes: [{ ...v.axes[0]!, model_m: [0] }] })).toThrow(/axis y/);
  });
});

describe("stability curve series", () => {
  it("puts the binding condition first, gaps for non-finite values, skips ragged ones", () => {
    const r = curveSeries({ omega_rad_s: [1, 10, 100], conditions: { "re_z22": [3, 2, 1], "det": [1, Number.NaN, 0.5], bad: [1] } }, "det");
    expect(r.series.map((s) => [s.name, s.binding])).toEqual([["det", true], ["re_z22", false]]);
    expect(r.series[0]?.values).toEqual([1, null, 0.5]);
    expect(r.skipped).toEqual(["bad"]);
  });
});
