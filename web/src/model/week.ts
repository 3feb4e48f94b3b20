// The week calendar of the schedule view: Monday-based weeks in local time, sessions placed in
// day columns with their start/end as fractions of the visible hours.

export function startOfWeek(d: Date): Date {
  const r = new Date(d.getFullYear(), d.getMonth(), d.getDate());
  const dow = (r.getDay() + 6) % 7; // Monday = 0
  r.setDate(r.getDate() - dow);
  return r;
}

export function addDays(d: Date, n: number): Date {
  const r = new Date(d.getTime());
  r.setDate(r.getDate() + n);
  return r;
}

export interface Placed<T> { item: T; day: number; top: number; height: number }

/** Place items with [start, end) into the 7 day columns of the week starting `weekStart`,
 *  clipped to the hours [fromHour, toHour). `top` and `height` are fractions of the column.
 *  Items spanning midnight appear in each day they touch. */
export function placeInWeek<T>(items: T[], span: (t: T) => [Date, Date], weekStart: Date, fromHour = 7, toHour = 20): Placed<T>[] {
  const out: Placed<T>[] = [];
  const hours = toHour - fromHour;
  for (const item of items) {
    const [s, e] = span(item);
    for (let day = 0; day < 7; day++) {
      const d0 = addDays(weekStart, day);
      const lo = new Date(d0.getFullYear(), d0.getMonth(), d0.getDate(), fromHour).getTime();
      const hi = new Date(d0.getFullYear(), d0.getMonth(), d0.getDate(), toHour).getTime();
      const a = Math.max(s.getTime(), lo);
      const b = Math.min(e.getTime(), hi);
      if (b <= a) continue;
      const msPerCol = hours * 3_600_000;
      out.push({ item, day, top: (a - lo) / msPerCol, height: (b - a) / msPerCol });
    }
  }
  return out;
}

/** Board tiles: one per patient with a running or scheduled session, the running one (else the
 *  soonest scheduled) chosen as the patient's current session. Sorted: running first, then by
 *  start time. */
export function boardSessions<T extends { patient_id: number; state: string; scheduled_start: string }>(entries: T[]): T[] {
  const best = new Map<number, T>();
  const rank = (e: T) => (e.state === "running" ? 0 : e.state === "scheduled" ? 1 : 2);
  for (const e of entries) {
    if (rank(e) === 2) continue;
    const cur = best.get(e.patient_id);
    if (!cur || rank(e) < rank(cur) || (rank(e) === rank(cur) && e.scheduled_start < cur.scheduled_start)) best.set(e.patient_id, e);
  }
  return [...best.values()].sort((a, b) => rank(a) - rank(b) || a.scheduled_start.localeCompare(b.scheduled_start));
}
