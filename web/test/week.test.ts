import { describe, expect, it } from "vitest";
import { addDays, boardSessions, placeInWeek, startOfWeek } from "../src/model/week";

describe("week calendar", () => {
  it("weeks start on Monday at local midnight", () => {
    const wed = new Date(2026, 11, 16, 15, 30); // Wed 16 Dec 2026
    const mon = startOfWeek(wed);
    expect(mon.getDay()).toBe(1);
    expect(mon.getDate()).toBe(14);
    expect(mon.getHours()).toBe(0);
    expect(startOfWeek(new Date(2026, 11, 20, 23)).getDate()).toBe(14); // Sunday belongs to the same week
  });

  it("places a session by day and fraction of the visible hours", () => {
    const week = new Date(2026, 11, 14);
    const s = { a: new Date(2026, 11, 15, 9, 0), b: new Date(2026, 11, 15, 10, 30) };
    const [p] = placeInWeek([s], (x) => [x.a, x.b], week, 8, 18);
    expect(p!.day).toBe(1);
    expect(p!.top).toBeCloseTo(0.1, 12);
    expect(p!.height).toBeCloseTo(0.15, 12);
  });

  it("puts overlapping sessions side by side in lanes, a cluster sharing one count", () => {
    const week = new Date(2026, 11, 14);
    const at = (h0: number, m0: number, h1: number, m1: number) => ({ a: new Date(2026, 11, 17, h0, m0), b: new Date(2026, 11, 17, h1, m1) });
    // three at once (time-sharing), one after them that overlaps only the last, one alone later
    const items = [at(15, 10, 16, 10), at(15, 12, 16, 12), at(15, 17, 16, 2), at(16, 5, 17, 5), at(18, 0, 18, 30)];
    const placed = placeInWeek(items, (x) => [x.a, x.b], week, 6, 22);
    const of = (i: number) => placed.find((p) => p.item === items[i])!;
    expect([0, 1, 2, 3].map((i) => of(i).lanes)).toEqual([3, 3, 3, 3]);
    expect(new Set([0, 1, 2].map((i) => of(i).lane)).size).toBe(3);
    // 16:05 starts after the 16:02 one ends: it reuses that lane, not a fourth
    expect(of(3).lane).toBe(of(2).lane);
    expect([of(4).lane, of(4).lanes]).toEqual([0, 1]);
    // drawn at least 10 % of the column tall, 16:05 also meets 16:02's box: a fourth lane
    const tall = placeInWeek(items, (x) => [x.a, x.b], week, 6, 22, 0.1);
    expect(tall.find((p) => p.item === items[3])!.lanes).toBe(4);
  });

  it("splits sessions across midnight and drops those outside the week or hours", () => {
    const week = new Date(2026, 11, 14);
    const over = { a: new Date(2026, 11, 14, 17), b: new Date(2026, 11, 15, 9) };
    const placed = placeInWeek([over], (x) => [x.a, x.b], week, 8, 18);
    expect(placed.map((p) => p.day)).toEqual([0, 1]);
    const night = { a: new Date(2026, 11, 14, 2), b: new Date(2026, 11, 14, 3) };
    const later = { a: addDays(week, 8), b: addDays(week, 8.1) };
    expect(placeInWeek([night, later], (x) => [x.a, x.b], week, 8, 18)).toEqual([]);
  });

  it("board: one tile per patient, the running session over scheduled ones, running first", () => {
    const e = (patient_id: number, state: string, scheduled_start: string, id: number) => ({ patient_id, state, scheduled_start, id });
    const tiles = boardSessions([
      e(1, "scheduled", "2026-12-14T10:00:00Z", 1), e(1, "running", "2026-12-14T11:00:00Z", 2),
      e(2, "scheduled", "2026-12-14T12:00:00Z", 3), e(2, "scheduled", "2026-12-14T09:00:00Z", 4),
      e(3, "completed", "2026-12-14T08:00:00Z", 5),
    ]);
    expect(tiles.map((t) => t.id)).toEqual([2, 4]);
  });
});
