import { describe, expect, it } from "vitest";
import { bodeCurves, dampingRatio, logspace, magDb, msdAtJw, phaseDeg, polyAtJw, rationalAtJw, zdSource } from "../src/model/bode";

describe("frequency responses", () => {
  it("evaluates descending polynomials at jω", () => {
    // 2 s² + 3 s + 5 at ω = 2: 2(-4) + 5 + j 6 = -3 + 6j
    expect(polyAtJw([2, 3, 5], 2)).toEqual({ re: -3, im: 6 });
  });

  it("the rational (M s² + B s + K)/s equals the reduced M s + B + K/s", () => {
    const [m, b, k] = [1.92, 55.54, 1454.52];
    for (const w of [0.5, 6.28, 100]) {
      const z = rationalAtJw([m, b, k], [1, 0], w);
      const r = msdAtJw(m, b, k, w);
      expect(z.re).toBeCloseTo(r.re, 9);
      expect(z.im).toBeCloseTo(r.im, 9);
    }
    // at resonance ω = √(K/M) the impedance is purely B
    const w0 = Math.sqrt(k / m);
    expect(phaseDeg(msdAtJw(m, b, k, w0))).toBeCloseTo(0, 9);
    expect(magDb(msdAtJw(m, b, k, w0))).toBeCloseTo(20 * Math.log10(b), 9);
    // stiffness-dominated at low frequency (−90°), mass-dominated at high (+90°)
    expect(phaseDeg(msdAtJw(m, b, k, 1e-3))).toBeCloseTo(-90, 1);
    expect(phaseDeg(msdAtJw(m, b, k, 1e5))).toBeCloseTo(90, 1);
  });

  it("damping ratio ζ = B / (2√(MK)) of the Table 3.1 average arm", () => {
    expect(dampingRatio(1.92, 55.54, 1454.52)).toBeCloseTo(55.54 / (2 * Math.sqrt(1.92 * 1454.52)), 12);
    expect(dampingRatio(1, 2, 1)).toBe(1);
  });

  it("logspace spans its ends inclusively", () => {
    const f = logspace(0.1, 100, 4);
    expect(f[0]).toBeCloseTo(0.1, 12);
    expect(f[1]).toBeCloseTo(1, 12);
    expect(f[3]).toBeCloseTo(100, 10);
    expect(() => logspace(0, 1, 10)).toThrow(RangeError);
  });

  it("reads Z_d from each `lar desired-impedance` shape", () => {
    expect(zdSource({ zd: { num: [1, 2], den: [1] } }, "y")).toEqual({ kind: "rational", num: [1, 2], den: [1] });
    const one = zdSource({ report_hz: [1, 2], response: [[1, 2], [3, 4]] }, "y");
    expect(one).toEqual({ kind: "sampled", hz: [1, 2], values: [{ re: 1, im: 2 }, { re: 3, im: 4 }] });
    const two = zdSource({ report_hz: [1], response: [{ xx: [5, 6], yy: [7, 8], xy: [0, 0], yx: [0, 0] }] }, "y");
    expect(two).toEqual({ kind: "sampled", hz: [1], values: [{ re: 7, im: 8 }] });
    expect(zdSource(null, "y")).toBeNull();
    expect(zdSource({ report_hz: [1, 2], response: [[1, 2]] }, "y")).toBeNull();
  });

  it("Bode curves of a Z_d equal to the reduced model coincide", () => {
    const red = { m: 2, b: 30, k: 800 };
    const c = bodeCurves({ kind: "rational", num: [2, 30, 800], den: [1, 0] }, red, 0.1, 50, 50);
    expect(c.hz.length).toBe(50);
    c.hz.forEach((_, i) => {
      expect(c.zdMagDb[i]).toBeCloseTo(c.redMagDb[i]!, 9);
      expect(c.zdPhaseDeg[i]).toBeCloseTo(c.redPhaseDeg[i]!, 9);
    });
    const none = bodeCurves(null, red);
    expect(none.zdMagDb.every(Number.isNaN)).toBe(true);
  });
});
