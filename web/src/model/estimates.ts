// The live identification of a TIL session as the dashboard plots it: the running estimates
// (server `identification` frames / GET /sessions/{id}/identification/live) turned into uPlot
// columns per parameter, and the one-line verdict. Pure functions, no DOM.

import type { LiveEstimate } from "../api/pending";

export type Param = "m" | "b" | "k";
export const PARAMS: readonly Param[] = ["m", "b", "k"];
export const PARAM_UNIT: Record<Param, string> = { m: "kg", b: "N·s/m", k: "N/m" };

/** Insert `e` into `list` (ordered by data time; a repeat of the same data time replaces the
 *  older one, so the REST history and the live frames can be merged in any order). */
export function mergeEstimate(list: LiveEstimate[], e: LiveEstimate): LiveEstimate[] {
  const out = list.filter((x) => !(x.data_s === e.data_s && x.final === e.final));
  out.push(e);
  out.sort((a, b) => a.data_s - b.data_s || Number(a.final) - Number(b.final));
  return out;
}

/** uPlot columns of `param` on `axis`: [data time s, estimate, 95 % low, 95 % high]; an
 *  estimate without a value (still waiting) is a gap. */
export function paramSeries(list: LiveEstimate[], axis: string, param: Param): [number[], (number | null)[], (number | null)[], (number | null)[]] {
  const t: number[] = [], v: (number | null)[] = [], lo: (number | null)[] = [], hi: (number | null)[] = [];
  for (const e of list) {
    const a = e.axes.find((x) => x.axis === axis);
    t.push(e.data_s);
    v.push(a?.[param] ?? null);
    lo.push(a?.ci95?.[param][0] ?? null);
    hi.push(a?.ci95?.[param][1] ?? null);
  }
  return [t, v, lo, hi];
}

/** The verdict line of the newest estimate. */
export function verdict(e: LiveEstimate | undefined): string {
  if (!e) return "Live identification: waiting for the first perturbations.";
  const pct = Math.round(e.half_width * 100);
  const axes = e.axes.map((a) => {
    if (a.m === null || a.b === null || a.k === null) return `${a.axis}: ${a.waiting ?? "waiting"}`;
    const w = a.relative_half_width;
    const widths = w ? PARAMS.map((p) => (w[p] === null ? "∞" : `±${(100 * (w[p] as number)).toFixed(1)} %`)).join(" / ") : "";
    return `${a.axis}: M ${a.m.toFixed(3)} kg, B ${a.b.toFixed(2)} N·s/m, K ${a.k.toFixed(1)} N/m (95 % ${widths}), ` +
      `${a.usable_perturbations} usable perturbations`;
  });
  const head = e.final ? `Final estimate over ${e.data_s.toFixed(1)} s` : `After ${e.data_s.toFixed(1)} s`;
  const tail = e.enough
    ? `enough data: every interval within ±${pct} %.`
    : `not enough data yet (intervals within ±${pct} % needed).`;
  return `${head} — ${axes.join("; ")} — ${tail}`;
}

/** The y range of `param`'s plot: estimates and intervals of the estimates the estimator calls
 *  `reliable` on any of `axes` (the first ones, from two or three perturbations, can be off by
 *  an order of magnitude and would flatten the converging curve), padded by a tenth of the
 *  span; null (auto-range) until one is reliable. */
export function paramRange(list: LiveEstimate[], axes: readonly string[], param: Param): [number, number] | null {
  let lo = Infinity, hi = -Infinity;
  for (const e of list) {
    for (const a of e.axes) {
      if (!a.reliable || !axes.includes(a.axis)) continue;
      for (const x of [a[param], a.ci95?.[param][0] ?? null, a.ci95?.[param][1] ?? null]) {
        if (x === null || !Number.isFinite(x)) continue;
        lo = Math.min(lo, x);
        hi = Math.max(hi, x);
      }
    }
  }
  if (!(lo <= hi)) return null;
  const pad = Math.max(0.1 * (hi - lo), 0.02 * Math.max(Math.abs(lo), Math.abs(hi)), 1e-9);
  return [lo - pad, hi + pad];
}
