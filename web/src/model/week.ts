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

/** `lane` of `lanes`: side-by-side position among the sessions it overlaps in its day (one
 *  therapist time-shared across patients has many at once). */
export interface Placed<T> { item: T; day: number; top: number; height: number; lane: number; lanes: number }

/** Place items with [start, end) into the 7 day columns of the week starting `weekStart`,
 *  clipped to the hours [fromHour, toHour). `top` and `height` are fractions of the column.
 *  Items spanning midnight appear in each day they touch. Items that overlap (as drawn, at
 *  least `minHeight` tall) share their day's width in lanes. */
export function placeInWeek<T>(items: T[], span: (t: T) => [Date, Date], weekStart: Date, fromHour = 7, toHour = 20, minHeight = 0): Placed<T>[] {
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
      out.push({ item, day, top: (a - lo) / msPerCol, height: (b - a) / msPerCol, lane: 0, lanes: 1 });
    }
  }
  assignLanes(out, minHeight);
  return out;
}

/** Greedy lanes per day: in start order, each item takes the first lane free at its top; a run
 *  of transitively overlapping items (a cluster) shares one lane count. */
function assignLanes<T>(placed: Placed<T>[], minHeight: number): void {
  const end = (p: Placed<T>) => p.top + Math.max(p.height, minHeight);
  for (let day = 0; day < 7; day++) {
    const items = placed.filter((p) => p.day === day).sort((a, b) => a.top - b.top || end(b) - end(a));
    let cluster: Placed<T>[] = [];
    let laneEnds: number[] = [];
    let clusterEnd = -Infinity;
    const close = () => {
      for (const p of cluster) p.lanes = laneEnds.length;
      cluster = [];
      laneEnds = [];
    };
    for (const p of items) {
      if (p.top >= clusterEnd) close();
      let lane = laneEnds.findIndex((e) => e <= p.top);
      if (lane < 0) lane = laneEnds.push(0) - 1;
      laneEnds[lane] = end(p);
      p.lane = lane;
      cluster.push(p);
      clusterEnd = cluster.length === 1 ? end(p) : Math.max(clusterEnd, end(p));
    }
    close();
  }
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
