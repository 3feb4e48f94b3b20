import { describe, expect, it } from "vitest";
import { mergeEstimate, paramRange, paramSeries, verdict } from "../src/model/estimates";
import type { LiveEstimate } from "../src/api/pending";
import { parseLiveMessage } from "../src/api/live";

function est(data_s: number, m: number | null, over: Partial<LiveEstimate> = {}): LiveEstimate {
  return {
    session_id: 7, samples: data_s * 1000, data_s, final: false, enough: false, half_width: 0.1, compute_ms: 1,
    axes: [{
      axis: "y", m, b: m === null ? null : 55, k: m === null ? null : 1450,
      ci95: m === null ? null : { m: [m * 0.9, m * 1.1], b: [50, 60], k: [1400, 1500] },
      relative_half_width: m === null ? null : { m: 0.1, b: 0.09, k: 0.03 },
      usable_perturbations: m === null ? 0 : 12, onsets: 13, reliable: m !== null,
      waiting: m === null ? "fewer than two perturbations detected" : null,
    }],
    ...over,
  };
}

describe("live identification model", () => {
  it("merges frames and history in data-time order without repeats", () => {
    let l: LiveEstimate[] = [];
    for (const e of [est(2, 1.8), est(1, null), est(2, 1.9), est(3, 1.92, { final: true })]) l = mergeEstimate(l, e);
    expect(l.map((e) => e.data_s)).toEqual([1, 2, 3]);
    expect(l[1]?.axes[0]?.m).toBe(1.9);
    const [t, v, lo, hi] = paramSeries(l, "y", "m");
    expect(t).toEqual([1, 2, 3]);
    expect(v).toEqual([null, 1.9, 1.92]);
    expect(lo[0]).toBeNull();
    expect(hi[2]).toBeCloseTo(1.92 * 1.1);
  });

  it("ranges the plot over the reliable estimates, not the wild first ones", () => {
    const wild = est(5, -20);
    const first = wild.axes[0]!;
    wild.axes = [{ ...first, reliable: false, ci95: { m: [-80, 40], b: [0, 400], k: [-9000, 9000] } }];
    expect(paramRange([wild], ["y"], "m")).toBeNull();
    const l = [wild, est(10, 1.8), est(20, 2.0)];
    const [lo, hi] = paramRange(l, ["y"], "m") ?? [NaN, NaN];
    // 1.8·0.9 … 2.0·1.1, padded by a tenth of the span
    const span = 2.2 - 1.62;
    expect(lo).toBeCloseTo(1.62 - 0.1 * span, 12);
    expect(hi).toBeCloseTo(2.2 + 0.1 * span, 12);
    expect(paramRange(l, ["x"], "m")).toBeNull();
    const [klo, khi] = paramRange(l, ["y"], "k") ?? [NaN, NaN];
    expect(klo).toBeGreaterThan(1300);
    expect(khi).toBeLessThan(1600);
  });

  it("says whether the session has enough data", () => {
    expect(verdict(undefined)).toMatch(/waiting/);
    expect(verdict(est(1, null))).toMatch(/fewer than two perturbations/);
    expect(verdict(est(20, 1.9))).toMatch(/not enough data yet \(intervals within ±10 % needed\)/);
    const done = verdict(est(60, 1.92, { enough: true, final: true }));
    expect(done).toMatch(/^Final estimate over 60.0 s/);
    expect(done).toMatch(/12 usable perturbations/);
    expect(done).toMatch(/enough data: every interval within ±10 %/);
  });

  it("parses the live frame and refuses a malformed one", () => {
    const e = est(5, 1.9);
    const m = parseLiveMessage(JSON.stringify({ type: "identification", ...e }));
    expect(m?.type).toBe("identification");
    expect(parseLiveMessage(JSON.stringify({ type: "identification", session_id: 7 }))).toBeNull();
  });
});
