// The stability workbench's form model: a bilateral position-error-based network with two
// terminations and a frequency grid, turned into the `lar stability` case JSON that
// POST /analysis/stability takes. Presets are the thesis chapter 5 examples.

export type TerminationKind = "passive" | "ISP" | "OSP" | "INP" | "ONP" | "DNP";
export interface BilateralForm {
  master: { m: number; b: number }; slave: { m: number; b: number };
  gains: { kvm: number; kpm: number; kvs: number; kps: number };
  terminations: { kind: TerminationKind; value: number }[];
  omega: { min: number; max: number; points: number };
}

export const PRESETS: Record<string, Record<string, unknown>> = {
  "Bilateral PEB, gain set 1 (ch. 5)": {
    network: { kind: "bilateral-peb", master: { m: 0.015, b: 0.01822 }, slave: { m: 0.015, b: 0.01822 }, gains: { kvm: 0.1, kpm: 20, kvs: 0.1, kps: 12 } },
    terminations: [{ kind: "INP", value: 0.01 }, { kind: "INP", value: 0.01 }],
    omega_rad_s: { min: 0.001, max: 10000, points: 2000 },
  },
  "Bilateral PEB, gain set 2 (ch. 5)": {
    network: { kind: "bilateral-peb", master: { m: 0.015, b: 0.01822 }, slave: { m: 0.015, b: 0.01822 }, gains: { kvm: 0.1, kpm: 32, kvs: 0.1, kps: 10 } },
    terminations: [{ kind: "INP", value: 0.01 }, { kind: "INP", value: 0.01 }],
    omega_rad_s: { min: 0.001, max: 10000, points: 2000 },
  },
  "Trilateral PEB, α = 0.5 (ch. 5)": {
    network: { kind: "trilateral-peb", masses: [0.015, 0.015, 0.015], alpha: 0.5, gains: { kvm1: 0.1, kpm1: 4, kvm2: 0.1, kpm2: 4, kvs: 0.2, kps: 8 } },
    terminations: [{ kind: "passive" }, { kind: "passive" }, { kind: "INP", value: 0.1 }],
    omega_rad_s: { min: 0.001, max: 10000, points: 2000 },
  },
  "1-DOF DFR teleoperator (Table 3.2)": {
    network: { kind: "dfr-1dof" },
    terminations: [{ kind: "passive" }, { kind: "passive" }],
  },
};

/** The case JSON of a bilateral form. Passive terminations carry no value. */
export function bilateralCase(f: BilateralForm): Record<string, unknown> {
  return {
    network: { kind: "bilateral-peb", master: { ...f.master }, slave: { ...f.slave }, gains: { ...f.gains } },
    terminations: f.terminations.map((t) => (t.kind === "passive" ? { kind: "passive" } : { kind: t.kind, value: t.value })),
    omega_rad_s: { ...f.omega },
  };
}

/** The form of a bilateral-PEB case, or null when the case is anything else (edit it as JSON). */
export function bilateralForm(c: Record<string, unknown>): BilateralForm | null {
  const n = c.network as Record<string, unknown> | undefined;
  if (!n || n.kind !== "bilateral-peb") return null;
  const t = c.terminations as { kind: TerminationKind; value?: number }[] | undefined;
  const w = (c.omega_rad_s ?? { min: 0.001, max: 10000, points: 2000 }) as BilateralForm["omega"];
  if (!Array.isArray(t) || t.length !== 2) return null;
  return {
    master: { ...(n.master as BilateralForm["master"]) }, slave: { ...(n.slave as BilateralForm["slave"]) },
    gains: { ...(n.gains as BilateralForm["gains"]) },
    terminations: t.map((x) => ({ kind: x.kind, value: x.value ?? 0 })), omega: { ...w },
  };
}

/** The binding condition of a verdict: the one with the smallest worst value. */
export function bindingCondition<T extends { name: string; min_value: number }>(conds: T[]): T | null {
  let best: T | null = null;
  for (const c of conds) if (best === null || c.min_value < best.min_value) best = c;
  return best;
}

/** One plotted condition of the per-frequency curve. */
export interface CurveSeries { name: string; values: (number | null)[]; binding: boolean }

/** The `curve` of a stability report (`{omega_rad_s, conditions: {name: values}}`) as plot
 *  series: the binding condition first, then the others by name; non-finite values become gaps
 *  (null); a condition whose length differs from the grid is left out (named in `skipped`). */
export function curveSeries(curve: { omega_rad_s: number[]; conditions: Record<string, number[]> | { name: string; values: number[] }[] },
  bindingName: string | null): { omega: number[]; series: CurveSeries[]; skipped: string[] } {
  const entries: [string, number[]][] = Array.isArray(curve.conditions)
    ? curve.conditions.map((c) => [c.name, c.values])
    : Object.entries(curve.conditions);
  const n = curve.omega_rad_s.length;
  const skipped: string[] = [];
  const series: CurveSeries[] = [];
  for (const [name, values] of entries) {
    if (!Array.isArray(values) || values.length !== n) {
      skipped.push(name);
      continue;
    }
    series.push({ name, values: values.map((v) => (typeof v === "number" && Number.isFinite(v) ? v : null)), binding: name === bindingName });
  }
  series.sort((a, b) => Number(b.binding) - Number(a.binding) || a.name.localeCompare(b.name));
  return { omega: curve.omega_rad_s, series, skipped };
}
