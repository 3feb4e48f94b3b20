// Number and unit formatting for the dashboard: SI units, fixed significant digits, so tiles
// keep their width while values change (no layout shift).

/** `value` with `digits` significant digits and an SI unit, e.g. fmtSi(0.0123, "m") = "12.3 mm". */
export function fmtSi(value: number, unit: string, digits = 3): string {
  if (!Number.isFinite(value)) return `— ${unit}`;
  if (value === 0) return `0 ${unit}`;
  const prefixes: [number, string][] = [[1e9, "G"], [1e6, "M"], [1e3, "k"], [1, ""], [1e-3, "m"], [1e-6, "µ"], [1e-9, "n"]];
  const a = Math.abs(value);
  const found = prefixes.find(([f]) => a >= f * (1 - 0.5 * 10 ** -digits));
  const [f, p] = found ?? [1e-9, "n"];
  return `${toSig(value / f, digits)} ${p}${unit}`;
}

/** Significant-digit formatting without exponent for |x| in [1e-3, 1e6). */
export function toSig(x: number, digits: number): string {
  if (!Number.isFinite(x)) return "—";
  if (x === 0) return "0";
  const a = Math.abs(x);
  if (a >= 1e6 || a < 1e-3) return x.toExponential(digits - 1);
  const decimals = Math.max(0, digits - 1 - Math.floor(Math.log10(a)));
  return x.toFixed(decimals);
}

/** Fixed-decimals with a sign slot, for streaming readouts: fmtFixed(1.5, 2) = "+1.50". */
export function fmtFixed(x: number, decimals: number): string {
  if (!Number.isFinite(x)) return "—";
  const s = Math.abs(x).toFixed(decimals);
  return (x < 0 && Number(s) !== 0 ? "−" : "+") + s;
}

/** Parameter with its interval: "1.92 [1.80, 2.05]". */
export function fmtCi(x: number, ci: { lo: number; hi: number } | null | undefined, digits = 3): string {
  const v = toSig(x, digits);
  return ci ? `${v} [${toSig(ci.lo, digits)}, ${toSig(ci.hi, digits)}]` : v;
}

/** Percentage with one decimal: "97.3 %". */
export function fmtPercent(x: number): string {
  return Number.isFinite(x) ? `${x.toFixed(1)} %` : "— %";
}

/** Link quality from round-trip time and loss: "good" ≤ 50 ms and < 1 %, "poor" > 150 ms or
 *  > 5 %, else "fair"; "unknown" without measurements. */
export type LinkQuality = "good" | "fair" | "poor" | "unknown";
export function linkQuality(rttMs: number | null, lossPercent: number | null): LinkQuality {
  if (rttMs === null && lossPercent === null) return "unknown";
  const r = rttMs ?? 0;
  const l = lossPercent ?? 0;
  if (r > 150 || l > 5) return "poor";
  if (r <= 50 && l < 1) return "good";
  return "fair";
}

/** A board tile's agent line: online state, link quality with its figures, last robot state,
 *  e.g. "home agent online · link good (3 ms, 0.0 % loss) · running". RTT under 10 ms gets
 *  one decimal. */
export function agentLinkText(who: string, st: { online: boolean; rtt_ms: number | null; loss_percent: number | null; state: string | null }): string {
  const q = linkQuality(st.rtt_ms, st.loss_percent);
  const figs = [
    ...(st.rtt_ms !== null ? [`${st.rtt_ms.toFixed(st.rtt_ms < 10 ? 1 : 0)} ms`] : []),
    ...(st.loss_percent !== null ? [`${st.loss_percent.toFixed(1)} % loss`] : []),
  ];
  return `${who} ${st.online ? "online" : "OFFLINE"} · link ${q}` + (figs.length ? ` (${figs.join(", ")})` : "") +
    (st.state ? ` · ${st.state}` : "");
}

/** Local time of day "HH:MM" of an RFC 3339 time. */
export function fmtTime(iso: string): string {
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? "—" : `${pad2(d.getHours())}:${pad2(d.getMinutes())}`;
}

/** Local day of an RFC 3339 time, e.g. "Thu 24 Dec" (the browser's language for the names). */
export function fmtDay(iso: string): string {
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? "—" : d.toLocaleDateString(undefined, { weekday: "short", day: "numeric", month: "short" });
}

/** Elapsed seconds as "m:ss". */
export function fmtElapsed(s: number): string {
  if (!Number.isFinite(s) || s < 0) return "—";
  const m = Math.floor(s / 60);
  return `${m}:${pad2(Math.floor(s % 60))}`;
}

export function pad2(n: number): string {
  return n < 10 ? `0${n}` : String(n);
}
