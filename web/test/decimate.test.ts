import { describe, expect, it } from "vitest";
import { EnergyIntegrator, minMaxDecimate } from "../src/model/decimate";

describe("minMaxDecimate", () => {
  it("keeps a one-sample spike and the minimum of every bucket", () => {
    const n = 10_000;
    const t = Array.from({ length: n }, (_, i) => i / 1000);
    const y = t.map((x) => Math.sin(2 * Math.PI * x));
    y[4321] = 50;
    const [ot, oy] = minMaxDecimate(t, y, 100);
    expect(ot.length).toBeLessThanOrEqual(200);
    expect(Math.max(...oy)).toBe(50);
    expect(Math.min(...oy)).toBeCloseTo(-1, 3);
    for (let i = 1; i < ot.length; i++) expect(ot[i]!).toBeGreaterThan(ot[i - 1]!);
  });

  it("returns short inputs unchanged", () => {
    expect(minMaxDecimate([0, 1, 2], [5, 6, 7], 10)).toEqual([[0, 1, 2], [5, 6, 7]]);
  });

  it("rejects mismatched lengths", () => {
    expect(() => minMaxDecimate([0, 1], [0], 1)).toThrow(RangeError);
  });
});

describe("EnergyIntegrator", () => {
  it("integrates constant power exactly: E = P·T", () => {
    const e = new EnergyIntegrator();
    for (let i = 0; i <= 100; i++) e.add(i * 0.01, 2.5);
    expect(e.energyJ).toBeCloseTo(2.5, 12);
  });

  it("integrates power linear in time exactly (trapezoid): ∫0^1 4t dt = 2", () => {
    const e = new EnergyIntegrator();
    for (let i = 0; i <= 10; i++) e.add(i / 10, 4 * (i / 10));
    expect(e.energyJ).toBeCloseTo(2, 12);
  });

  it("skips non-finite samples and restarts after reset", () => {
    const e = new EnergyIntegrator();
    e.add(0, 1);
    e.add(1, NaN);
    e.add(2, 1);
    expect(e.energyJ).toBeCloseTo(2, 12);
    e.reset();
    expect(e.energyJ).toBe(0);
  });
});
