// TOOL validation (thesis Fig. 3.8 / 4.12): the slave's actual position against the position the
// prescribed impedance model predicts, per axis, from GET /sessions/{id}/validation. Pure.

import type { Validation } from "../api/pending";

export interface ValidationAxis {
  axis: string; t_s: number[]; actual_mm: number[]; model_mm: number[];
  rms_mm: number; max_mm: number;
  /** The prescribed M, B, K of this axis, when the answer names them. */
  impedance: { m: number; b: number; k: number } | null;
}

/** Per-axis plot data in millimetres (the excursions are a few mm to cm). Throws a RangeError
 *  naming the axis when an array's length differs from `t_s` (a malformed answer must not be
 *  plotted shifted). */
export function validationAxes(v: Validation): ValidationAxis[] {
  const n = v.t_s.length;
  return v.axes.map((a) => {
    if (a.actual_m.length !== n || a.model_m.length !== n) {
      throw new RangeError(`validation axis ${a.axis}: ${a.actual_m.length} actual and ${a.model_m.length} model samples for ${n} times`);
    }
    const imp = v.impedance.find((i) => i.axis === a.axis);
    return {
      axis: a.axis, t_s: v.t_s,
      actual_mm: a.actual_m.map((x) => x * 1000), model_mm: a.model_m.map((x) => x * 1000),
      rms_mm: a.error_m.rms * 1000, max_mm: a.error_m.max * 1000,
      impedance: imp ? { m: imp.m, b: imp.b, k: imp.k } : null,
    };
  });
}
