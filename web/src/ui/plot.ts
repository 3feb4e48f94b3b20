// uPlot wrappers. Every plot lives in a container of fixed size (CSS), so streaming data never
// shifts the layout. Live plots are redrawn by one shared requestAnimationFrame loop, only when
// their ring buffer changed — never per websocket message.

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import type { RingSeries } from "../model/ring";

export const COLORS = ["#1f6fd1", "#d14b1f", "#2e9b4f", "#8a4fd1", "#b08900", "#555"];

export interface SeriesSpec { label: string; unit?: string; scale?: string; color?: string; dash?: number[]; points?: boolean; show?: boolean }

export interface PlotSpec {
  width: number; height: number; title?: string;
  xLabel?: string; xLog?: boolean; time?: boolean;
  series: SeriesSpec[];
  /** Extra axis for a second scale (e.g. position on the right). */
  scales?: Record<string, { label: string; side?: 1 | 3; log?: boolean; tickScale?: number }>;
  yLabel?: string; yLog?: boolean;
  /** asinh y scale (linear near 0, logarithmic beyond ±yAsinh): for signed values over decades. */
  yAsinh?: number;
  legend?: boolean;
  /** Vertical markers (x values) drawn over the plot, e.g. perturbation onsets. */
  markers?: () => number[];
  /** The y range to show, asked on every redraw (null: auto-range over the data). */
  yRange?: () => [number, number] | null;
  /** Shown y tick values are the data's times this (e.g. 1000: metres drawn as mm). */
  yTickScale?: number;
}

/** Linear auto-range that keeps a flat series (a held robot: position exactly 0) readable: a
 * band of ±10 % around the value, at least ±1e-3 (1 mm of a position), instead of uPlot's
 * default 0–100 or a band of micrometres. */
const flatSafeRange: uPlot.Range.Function = (_u, min, max) => {
  if (min == null || max == null || !Number.isFinite(min) || !Number.isFinite(max)) return [-1, 1];
  if (min === max) {
    const pad = Math.max(Math.abs(min) * 0.1, 1e-3);
    return [min - pad, max + pad];
  }
  return uPlot.rangeNum(min, max, 0.1, true);
};

/** A time axis (seconds) over a single instant: a week around it. (uPlot widens one instant
 *  to 86 400 / 1e-3 s, about three years, before asking the range, hence the look at the data.) */
const timeRange: uPlot.Range.Function = (u, min, max) => {
  const xs = u.data[0];
  const first = xs?.[0], last = xs?.[xs.length - 1];
  const halfWeekS = 3.5 * 86_400;
  if (first != null && first === last && Number.isFinite(first)) return [first - halfWeekS, first + halfWeekS];
  if (min == null || max == null || !Number.isFinite(min) || !Number.isFinite(max)) return [0, 1];
  return [min, max];
};

export function makePlot(target: HTMLElement, spec: PlotSpec, data: uPlot.AlignedData): uPlot {
  const scales: uPlot.Scales = { x: spec.time ? { time: true, distr: 1, range: timeRange } : { time: false, distr: spec.xLog ? 3 : 1 } };
  const scaledTicks = (k: number | undefined): Pick<uPlot.Axis, "values"> =>
    k ? { values: (_u, splits) => splits.map((v) => String(+(v * k).toPrecision(6))) } : {};
  const axes: uPlot.Axis[] = [{ label: spec.xLabel }, { label: spec.yLabel, scale: "y", ...scaledTicks(spec.yTickScale) }];
  const yRange = spec.yRange;
  const linearY: uPlot.Range.Function = yRange ? (u, min, max) => yRange() ?? flatSafeRange(u, min, max, "y") : flatSafeRange;
  scales.y = spec.yAsinh ? { distr: 4, asinh: spec.yAsinh } : spec.yLog ? { distr: 3 } : { distr: 1, range: linearY };
  for (const [name, s] of Object.entries(spec.scales ?? {})) {
    scales[name] = s.log ? { distr: 3 } : { distr: 1, range: flatSafeRange };
    axes.push({ scale: name, label: s.label, side: s.side ?? 1, grid: { show: false }, ...scaledTicks(s.tickScale) });
  }
  const markers = spec.markers;
  const opts: uPlot.Options = {
    width: spec.width,
    height: spec.height,
    title: spec.title,
    scales,
    axes,
    legend: { show: spec.legend ?? true, live: false },
    cursor: { drag: { x: false, y: false } },
    series: [
      { label: spec.xLabel ?? "x" },
      ...spec.series.map((s, i) => ({
        label: s.unit ? `${s.label} (${s.unit})` : s.label,
        scale: s.scale ?? "y",
        stroke: s.color ?? COLORS[i % COLORS.length],
        width: 1.5,
        dash: s.dash,
        points: { show: s.points ?? false },
        spanGaps: false,
        show: s.show ?? true,
      })),
    ],
    hooks: markers ? {
      draw: [(u: uPlot) => {
        const ctx = u.ctx;
        ctx.save();
        ctx.strokeStyle = "#c0392b";
        ctx.setLineDash([4, 3]);
        ctx.lineWidth = 1;
        for (const x of markers()) {
          const px = u.valToPos(x, "x", true);
          if (px < u.bbox.left || px > u.bbox.left + u.bbox.width) continue;
          ctx.beginPath();
          ctx.moveTo(px, u.bbox.top);
          ctx.lineTo(px, u.bbox.top + u.bbox.height);
          ctx.stroke();
        }
        ctx.restore();
      }],
    } : {},
  };
  const u = new uPlot(opts, data, target);
  // Series drawn hidden are other channels of a shared buffer (see views/session.ts), not
  // choices: they stay out of the legend, where they would carry this plot's unit.
  // (The x series has a row of its own only in a live legend.)
  const rows = u.root.querySelectorAll<HTMLElement>(".u-legend .u-series");
  const first = rows.length - spec.series.length;
  spec.series.forEach((s, i) => {
    const row = rows[first + i];
    if (s.show === false && row) row.style.display = "none";
  });
  return u;
}

/** A plot fed by a ring buffer and redrawn on animation frames when the buffer changed. */
export interface LivePlot { plot: uPlot; ring: RingSeries; windowS: number; seen: number }

const livePlots = new Set<LivePlot>();
let rafId = 0;
/** Frames rendered by the loop (exposed on window for the browser tests' fps measurement). */
export const frameStats = { frames: 0, redraws: 0 };

function frame(): void {
  frameStats.frames++;
  for (const lp of livePlots) {
    if (lp.ring.version === lp.seen) continue;
    lp.seen = lp.ring.version;
    const cols = lp.ring.view();
    const tEnd = lp.ring.lastTime();
    lp.plot.batch(() => {
      lp.plot.setData(cols as unknown as uPlot.AlignedData, false);
      if (Number.isFinite(tEnd)) lp.plot.setScale("x", { min: tEnd - lp.windowS, max: tEnd });
    });
    frameStats.redraws++;
  }
  rafId = livePlots.size > 0 ? requestAnimationFrame(frame) : 0;
}

export function attachLive(plot: uPlot, ring: RingSeries, windowS: number): LivePlot {
  const lp: LivePlot = { plot, ring, windowS, seen: -1 };
  livePlots.add(lp);
  if (!rafId) rafId = requestAnimationFrame(frame);
  return lp;
}

export function detachLive(lp: LivePlot): void {
  if (livePlots.delete(lp)) lp.plot.destroy();
}

/** Detach every live plot (on route change). */
export function detachAllLive(): void {
  for (const lp of [...livePlots]) detachLive(lp);
}

(globalThis as { tandemFrameStats?: typeof frameStats }).tandemFrameStats = frameStats;

/** Width for a plot in `container`: `max` px, or less on a narrow screen (tablet portrait).
 *  Chosen once at creation, so the layout never changes while data streams. */
export function plotWidth(container: HTMLElement, max: number): number {
  const w = container.clientWidth;
  return w > 0 ? Math.max(320, Math.min(max, w - 4)) : max;
}
