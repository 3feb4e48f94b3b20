// Frequency responses for the prescription view (Fig. 3.7 / 4.11): Z_d as filed by the
// learn-and-replay job (the `lar desired-impedance` report) against the reduced M s + B + K/s.
// Pure functions; no plotting here.

export interface Complex { re: number; im: number }

/** Evaluate a polynomial with DESCENDING coefficients at s = jω (Horner). */
export function polyAtJw(desc: readonly number[], omega: number): Complex {
  let re = 0;
  let im = 0;
  for (const c of desc) {
    // (re + j im)(j ω) + c
    const nr = -im * omega + c;
    const ni = re * omega;
    re = nr;
    im = ni;
  }
  return { re, im };
}

export function div(a: Complex, b: Complex): Complex {
  const d = b.re * b.re + b.im * b.im;
  return { re: (a.re * b.re + a.im * b.im) / d, im: (a.im * b.re - a.re * b.im) / d };
}

/** num(jω)/den(jω), descending coefficients (as `lar` prints `zd`). */
export function rationalAtJw(num: readonly number[], den: readonly number[], omega: number): Complex {
  return div(polyAtJw(num, omega), polyAtJw(den, omega));
}

/** Z(jω) = j ω M + B + K/(j ω) = B + j(ω M − K/ω): the reduced mass-spring-damper impedance. */
export function msdAtJw(m: number, b: number, k: number, omega: number): Complex {
  return { re: b, im: omega * m - k / omega };
}

export function magDb(z: Complex): number {
  return 20 * Math.log10(Math.hypot(z.re, z.im));
}
export function phaseDeg(z: Complex): number {
  return (Math.atan2(z.im, z.re) * 180) / Math.PI;
}

/** `points` frequencies spaced logarithmically from lo to hi inclusive. */
export function logspace(lo: number, hi: number, points: number): number[] {
  if (!(lo > 0 && hi > lo) || points < 2) throw new RangeError("need 0 < lo < hi and points ≥ 2");
  const a = Math.log10(lo);
  const step = (Math.log10(hi) - a) / (points - 1);
  return Array.from({ length: points }, (_, i) => 10 ** (a + i * step));
}

/** Damping ratio ζ = B / (2 √(M K)) of the reduced impedance (thesis 3.4). */
export function dampingRatio(m: number, b: number, k: number): number {
  return b / (2 * Math.sqrt(m * k));
}

/** A sampled or analytic Z_d for one axis. */
export type ZdSource =
  | { kind: "rational"; num: number[]; den: number[] }
  | { kind: "sampled"; hz: number[]; values: Complex[] };

/** Read Z_d for `axis` out of a prescription's `z_d` JSON: `{zd:{num,den}}` or `{num,den}`
 *  (1-DOF), else the sampled `{report_hz, response}` of `lar desired-impedance` (1-DOF:
 *  `[re, im]` per frequency; 2-DOF: `{xx, yy, …}` per frequency, diagonal term of `axis`).
 *  Returns null when the JSON has none of these. */
export function zdSource(zd: unknown, axis: string): ZdSource | null {
  if (typeof zd !== "object" || zd === null) return null;
  const o = zd as Record<string, unknown>;
  const rat = (v: unknown): ZdSource | null => {
    if (typeof v !== "object" || v === null) return null;
    const r = v as Record<string, unknown>;
    return isNums(r.num) && isNums(r.den) ? { kind: "rational", num: r.num as number[], den: r.den as number[] } : null;
  };
  const direct = rat(o.zd) ?? rat(o);
  if (direct) return direct;
  if (isNums(o.report_hz) && Array.isArray(o.response)) {
    const hz = o.report_hz as number[];
    const key = `${axis}${axis}`;
    const values: Complex[] = [];
    for (const r of o.response as unknown[]) {
      const pair = Array.isArray(r) ? r : typeof r === "object" && r !== null ? (r as Record<string, unknown>)[key] : null;
      if (!Array.isArray(pair) || pair.length !== 2 || !isNums(pair)) return null;
      values.push({ re: pair[0] as number, im: pair[1] as number });
    }
    return values.length === hz.length ? { kind: "sampled", hz, values } : null;
  }
  return null;
}

function isNums(v: unknown): boolean {
  return Array.isArray(v) && v.length > 0 && v.every((x) => typeof x === "number" && Number.isFinite(x));
}

export interface BodeCurves {
  hz: number[];
  zdMagDb: number[]; zdPhaseDeg: number[];
  redMagDb: number[]; redPhaseDeg: number[];
}

/** Bode data of Z_d (from `src`) and the reduced M s + B + K/s on the same frequencies (Hz):
 *  the sampled frequencies when Z_d is sampled, else `points` log-spaced in [loHz, hiHz]. */
export function bodeCurves(src: ZdSource | null, red: { m: number; b: number; k: number }, loHz = 0.1, hiHz = 100, points = 200): BodeCurves {
  const hz = src?.kind === "sampled" ? src.hz.slice() : logspace(loHz, hiHz, points);
  const out: BodeCurves = { hz, zdMagDb: [], zdPhaseDeg: [], redMagDb: [], redPhaseDeg: [] };
  hz.forEach((f, i) => {
    const w = 2 * Math.PI * f;
    const r = msdAtJw(red.m, red.b, red.k, w);
    out.redMagDb.push(magDb(r));
    out.redPhaseDeg.push(phaseDeg(r));
    const z = src === null ? null : src.kind === "rational" ? rationalAtJw(src.num, src.den, w) : (src.values[i] as Complex);
    out.zdMagDb.push(z ? magDb(z) : NaN);
    out.zdPhaseDeg.push(z ? phaseDeg(z) : NaN);
  });
  return out;
}
