// The live identification panel of a TIL session's page: M, B, K per axis converging as the
// perturbations come (estimate with its 95 % interval, against the seconds of data; the y range
// follows the reliable estimates), and the verdict line (usable perturbations, "enough data"
// once every interval is within the server's ±half-width). Fed by the live `identification` frames, seeded from the REST history
// for a page opened mid-session.

import type uPlot from "uplot";
import type { LiveEstimate } from "../api/pending";
import { mergeEstimate, PARAM_UNIT, PARAMS, paramRange, paramSeries, verdict, type Param } from "../model/estimates";
import { h } from "../ui/dom";
import { COLORS, makePlot, type SeriesSpec } from "../ui/plot";

const W = 390;
const H = 170;
const NAMES: Record<Param, string> = { m: "M", b: "B", k: "K" };

export interface LiveIdentificationPanel {
  root: HTMLElement;
  add(e: LiveEstimate): void;
}

export function liveIdentificationPanel(): LiveIdentificationPanel {
  const line = h("p", { class: "live-ident-verdict", role: "status", "aria-live": "polite" }, verdict(undefined));
  const grid = h("div", { class: "plot-grid" });
  const root = h("section", { class: "live-identification", "data-enough": "false" },
    h("h2", {}, "Live identification (pooled estimator, 95 % intervals)"), line, grid);
  let list: LiveEstimate[] = [];
  let axes: string[] = [];
  const plots = new Map<Param, uPlot>();

  const build = () => {
    grid.replaceChildren();
    plots.clear();
    for (const p of PARAMS) {
      const box = h("figure", { class: "plot-box", style: `width:${W}px;height:${H + 60}px`, "aria-label": `${NAMES[p]} estimate over the session`, "data-param": p });
      grid.append(box);
      const series: SeriesSpec[] = axes.flatMap((a, i) => [
        { label: `${NAMES[p]}${a}`, unit: PARAM_UNIT[p], color: COLORS[i % COLORS.length], points: true },
        { label: `${a} 95 % low`, color: COLORS[i % COLORS.length], dash: [4, 4] },
        { label: `${a} 95 % high`, color: COLORS[i % COLORS.length], dash: [4, 4] },
      ]);
      plots.set(p, makePlot(box, { width: W, height: H, title: `${NAMES[p]} (${PARAM_UNIT[p]})`, xLabel: "data (s)", yLabel: PARAM_UNIT[p], series, yRange: () => paramRange(list, axes, p) }, data(p)));
    }
  };
  const data = (p: Param): uPlot.AlignedData => {
    const cols: (number | null)[][] = [];
    let t: number[] = [];
    for (const a of axes) {
      const [x, v, lo, hi] = paramSeries(list, a, p);
      t = x;
      cols.push(v, lo, hi);
    }
    return [t, ...cols] as unknown as uPlot.AlignedData;
  };

  return {
    root,
    add(e: LiveEstimate) {
      list = mergeEstimate(list, e);
      const names = e.axes.map((a) => a.axis);
      if (names.join() !== axes.join()) {
        axes = names;
        build();
      } else {
        for (const [p, plot] of plots) plot.setData(data(p));
      }
      const newest = list[list.length - 1] ?? e;
      line.textContent = verdict(newest);
      root.dataset.enough = String(newest.enough);
      root.dataset.final = String(newest.final);
      root.dataset.estimates = String(list.length);
    },
  };
}
