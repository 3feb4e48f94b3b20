// The identification report's view model: Table 3.1-style rows and the thesis method's window
// sweep (Fig. 3.6), read from GET /sessions/{id}/identification as the server files it — per
// axis and method, with `details` holding `window_ms`, `n_positive`, `n_total` and (thesis
// method) `sweep` rows `{window_ms, n_fitted, n_positive, mean_vaf, mean_m, mean_b, mean_k}` and
// `selected_window_ms`. A top-level `sweep` (older assumed shape) is accepted too. Pure.

import type { AxisIdentification } from "../api/types";

export interface SweepPoint {
  axis: string; window_ms: number; count: number; n_total: number;
  vaf_percent: number | null; m: number | null; b: number | null; k: number | null;
}
export interface AxisSweep { axis: string; points: SweepPoint[]; selected_ms: number | null }
export interface ReportRow {
  axis: string; method: string; m: number; b: number; k: number;
  m_ci: AxisIdentification["m_ci"]; b_ci: AxisIdentification["b_ci"]; k_ci: AxisIdentification["k_ci"];
  n_positive: number | null; n_total: number | null; window_ms: number | null; vaf_percent: number; reliable: boolean | null;
}

type AxisIn = AxisIdentification & { reliable?: boolean | null; details?: unknown };
const num = (v: unknown): number | null => (typeof v === "number" && Number.isFinite(v) ? v : null);
const rec = (v: unknown): Record<string, unknown> => (typeof v === "object" && v !== null ? v as Record<string, unknown> : {});

export function reportRows(axes: readonly AxisIn[]): ReportRow[] {
  return axes.map((a) => {
    const d = rec(a.details);
    return {
      axis: a.axis, method: a.method, m: a.m, b: a.b, k: a.k, m_ci: a.m_ci, b_ci: a.b_ci, k_ci: a.k_ci,
      n_positive: num(a.n_positive) ?? num(d.n_positive), n_total: num(a.n_total) ?? num(d.n_total),
      window_ms: num(a.window_ms) ?? num(d.window_ms) ?? ((a.window_end_s - a.window_start_s) * 1000 || null),
      vaf_percent: a.vaf_percent, reliable: typeof a.reliable === "boolean" ? a.reliable : null,
    };
  }).sort((x, y) => x.axis.localeCompare(y.axis) || x.method.localeCompare(y.method));
}

/** The window sweep per axis, sorted by window; empty when the server filed none. */
export function sweeps(ident: { axes: readonly AxisIn[]; sweep?: unknown }): AxisSweep[] {
  const out = new Map<string, AxisSweep>();
  const add = (axis: string, r: Record<string, unknown>) => {
    const w = num(r.window_ms);
    if (w === null) return;
    let s = out.get(axis);
    if (!s) out.set(axis, s = { axis, points: [], selected_ms: null });
    s.points.push({
      axis, window_ms: w,
      count: num(r.count) ?? num(r.n_positive) ?? 0,
      n_total: num(r.n_total) ?? num(r.n_fitted) ?? 0,
      vaf_percent: num(r.vaf_percent) ?? num(r.mean_vaf),
      m: num(r.m) ?? num(r.mean_m), b: num(r.b) ?? num(r.mean_b), k: num(r.k) ?? num(r.mean_k),
    });
  };
  for (const a of ident.axes) {
    const d = rec(a.details);
    if (!Array.isArray(d.sweep)) continue;
    for (const r of d.sweep) add(a.axis, rec(r));
    const s = out.get(a.axis);
    if (s) s.selected_ms = num(d.selected_window_ms) ?? num(d.window_ms);
  }
  if (out.size === 0 && Array.isArray(ident.sweep)) {
    for (const r of ident.sweep) add(String(rec(r).axis ?? "y"), rec(r));
    for (const s of out.values()) s.selected_ms = num(ident.axes.find((a) => a.axis === s.axis)?.window_ms);
  }
  for (const s of out.values()) s.points.sort((a, b) => a.window_ms - b.window_ms);
  return [...out.values()].sort((a, b) => a.axis.localeCompare(b.axis));
}
