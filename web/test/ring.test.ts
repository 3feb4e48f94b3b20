import { describe, expect, it } from "vitest";
import { RingSeries } from "../src/model/ring";

describe("RingSeries", () => {
  it("returns samples oldest-first before and after wrapping", () => {
    const r = new RingSeries(4, 2);
    for (let i = 0; i < 3; i++) r.push(i, [10 * i, -i]);
    let [t, a, b] = r.view();
    expect(Array.from(t!)).toEqual([0, 1, 2]);
    expect(Array.from(a!)).toEqual([0, 10, 20]);
    expect(Array.from(b!)).toEqual([-0, -1, -2]);
    for (let i = 3; i < 7; i++) r.push(i, [10 * i, -i]);
    [t, a] = r.view();
    expect(r.length).toBe(4);
    expect(Array.from(t!)).toEqual([3, 4, 5, 6]);
    expect(Array.from(a!)).toEqual([30, 40, 50, 60]);
    expect(r.lastTime()).toBe(6);
    expect(r.last(1)).toBe(-6);
  });

  it("never grows beyond its capacity and marks missing channels NaN", () => {
    const r = new RingSeries(3, 2);
    for (let i = 0; i < 1000; i++) r.push(i, [i]);
    const [t, a, b] = r.view();
    expect(t!.length).toBe(3);
    expect(Array.from(a!)).toEqual([997, 998, 999]);
    expect(Array.from(b!).every(Number.isNaN)).toBe(true);
  });

  it("bumps its version on every change so renderers can skip idle frames", () => {
    const r = new RingSeries(2, 1);
    const v0 = r.version;
    r.push(0, [1]);
    expect(r.version).toBe(v0 + 1);
    r.clear();
    expect(r.version).toBe(v0 + 2);
    expect(r.length).toBe(0);
    expect(r.lastTime()).toBeNaN();
  });

  it("rejects degenerate sizes", () => {
    expect(() => new RingSeries(1, 1)).toThrow(RangeError);
    expect(() => new RingSeries(10, 0)).toThrow(RangeError);
  });
});
