import { describe, expect, it } from "vitest";
import { fmtCi, fmtElapsed, fmtFixed, fmtPercent, fmtSi, linkQuality, toSig } from "../src/model/format";

describe("formatting", () => {
  it("uses SI prefixes with significant digits", () => {
    expect(fmtSi(0.0123, "m")).toBe("12.3 mm");
    expect(fmtSi(1454.52, "N/m")).toBe("1.45 kN/m");
    expect(fmtSi(-0.5, "N")).toBe("-500 mN");
    expect(fmtSi(0, "J")).toBe("0 J");
    expect(fmtSi(NaN, "J")).toBe("— J");
  });

  it("formats significant digits without exponent in the usual range", () => {
    expect(toSig(55.54, 3)).toBe("55.5");
    expect(toSig(1.92, 3)).toBe("1.92");
    expect(toSig(0.001234, 2)).toBe("0.0012");
    expect(toSig(1.5e7, 2)).toBe("1.5e+7");
  });

  it("keeps a sign slot so streaming readouts do not change width", () => {
    expect(fmtFixed(1.5, 2)).toBe("+1.50");
    expect(fmtFixed(-1.5, 2)).toBe("−1.50");
    expect(fmtFixed(-0.0001, 2)).toBe("+0.00");
    expect(fmtFixed(1.5, 2).length).toBe(fmtFixed(-1.5, 2).length);
  });

  it("prints a parameter with its confidence interval", () => {
    expect(fmtCi(1.92, { lo: 1.8, hi: 2.05 })).toBe("1.92 [1.80, 2.05]");
    expect(fmtCi(1.92, null)).toBe("1.92");
    expect(fmtPercent(97.34)).toBe("97.3 %");
    expect(fmtElapsed(125.7)).toBe("2:05");
  });

  it("grades link quality at the documented thresholds", () => {
    expect(linkQuality(null, null)).toBe("unknown");
    expect(linkQuality(20, 0)).toBe("good");
    expect(linkQuality(50, 0.9)).toBe("good");
    expect(linkQuality(51, 0)).toBe("fair");
    expect(linkQuality(20, 1)).toBe("fair");
    expect(linkQuality(151, 0)).toBe("poor");
    expect(linkQuality(10, 5.1)).toBe("poor");
  });
});
