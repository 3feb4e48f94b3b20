// @vitest-environment happy-dom
// makePlot's legend and y range in a DOM (happy-dom has no 2-D canvas: a context that ignores
// every call stands in, so only the DOM and the scales are checked).
import { describe, expect, it } from "vitest";
import { makePlot } from "../src/ui/plot";

const noop = new Proxy({}, { get: (_t, k) => (k === "measureText" ? () => ({ width: 0 }) : k === "canvas" ? undefined : () => undefined) });
HTMLCanvasElement.prototype.getContext = (() => noop) as unknown as typeof HTMLCanvasElement.prototype.getContext;
// …and no Path2D, which uPlot's line paths are built on.
(globalThis as { Path2D?: unknown }).Path2D ??= class { constructor() { return new Proxy(this, { get: () => () => undefined }); } };
const settled = () => new Promise((r) => setTimeout(r, 0));

const legendRows = (box: HTMLElement) =>
  [...box.querySelectorAll<HTMLElement>(".u-legend .u-series")].filter((r) => r.style.display !== "none").map((r) => r.textContent?.trim());

describe("makePlot", () => {
  it("keeps series drawn hidden (other channels of a shared buffer) out of the legend", () => {
    const box = document.createElement("div");
    document.body.append(box);
    makePlot(box, {
      width: 300, height: 150, xLabel: "t (s)",
      series: [{ label: "y", unit: "m" }, { label: "vy", unit: "m", show: false }, { label: "Fy", unit: "m", show: false }, { label: "y patient", unit: "m" }],
    }, [[0, 1], [0, 1], [0, 1], [0, 1], [0, 1]]);
    expect(legendRows(box)).toEqual(["y (m)", "y patient (m)"]);
  });

  it("takes the y range from yRange, and auto-ranges while it says null", async () => {
    const box = document.createElement("div");
    document.body.append(box);
    let range: [number, number] | null = null;
    const u = makePlot(box, { width: 300, height: 150, series: [{ label: "M", unit: "kg" }], yRange: () => range }, [[0, 1, 2], [-20, 1.9, 1.92]]);
    await settled();
    expect(u.scales.y?.min).toBeLessThanOrEqual(-20);
    range = [1.5, 2.5];
    u.setData([[0, 1, 2, 3], [-20, 1.9, 1.92, 1.93]]);
    await settled();
    expect([u.scales.y?.min, u.scales.y?.max]).toEqual([1.5, 2.5]);
  });

  it("shows a week around a time series' single point", async () => {
    const box = document.createElement("div");
    document.body.append(box);
    const t = Date.UTC(2026, 11, 24) / 1000;
    const u = makePlot(box, { width: 300, height: 150, time: true, series: [{ label: "rms", unit: "mm", points: true }] }, [[t], [0.1]]);
    await settled();
    expect([u.scales.x?.min, u.scales.x?.max]).toEqual([t - 3.5 * 86_400, t + 3.5 * 86_400]);
  });

  it("shows metres as mm ticks when asked, the data staying in SI", async () => {
    const box = document.createElement("div");
    document.body.append(box);
    const u = makePlot(box, { width: 300, height: 150, yLabel: "mm", yTickScale: 1e3, series: [{ label: "y", unit: "mm" }] }, [[0, 1, 2], [0, 0.001, 0.002]]);
    await settled();
    const values = u.axes[1]?.values as (u: unknown, splits: number[]) => string[];
    expect(values(u, [0, 0.0005, 0.002])).toEqual(["0", "0.5", "2"]);
    expect(u.data[1]).toEqual([0, 0.001, 0.002]);
  });

  it("gives a flat series a band of at least ±1e-3 around it", async () => {
    const box = document.createElement("div");
    document.body.append(box);
    const u = makePlot(box, { width: 300, height: 150, series: [{ label: "y", unit: "mm" }] }, [[0, 1, 2], [1e-6, 1e-6, 1e-6]]);
    await settled();
    expect(u.scales.y?.min).toBeCloseTo(1e-6 - 1e-3, 12);
    expect(u.scales.y?.max).toBeCloseTo(1e-6 + 1e-3, 12);
  });
});
