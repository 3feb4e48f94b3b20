// Identification report of a finished TIL session: Table 3.1-style parameters with confidence
// intervals, the window sweep (Fig. 3.6 / 4.8) and model-versus-measured force of one
// perturbation.

import type { View } from "../app";
import type uPlot from "uplot";
import type { Identification } from "../api";
import { reportRows, sweeps, type SweepPoint } from "../model/report";
import { ApiError } from "../api";
import { fmtCi, fmtPercent, toSig } from "../model/format";
import { errorText, h, statusLine } from "../ui/dom";
import { makePlot, plotWidth } from "../ui/plot";

const SW = 380;
const SH = 170;

export const reportView: View = (ctx, root, params) => {
  const id = Number(params[0]);
  const status = statusLine();
  root.append(h("h1", {}, `Identification — session ${id}`), status);
  let timer: ReturnType<typeof setTimeout> | undefined;

  const render = (r: Identification) => {
    const s = ctx.sessions.get(id);
    const tbody = h("tbody");
    for (const a of reportRows(r.axes)) {
      const pos = a.n_positive !== null && a.n_total ? `${a.n_positive}/${a.n_total} (${fmtPercent((100 * a.n_positive) / a.n_total)})` : "—";
      const tw = a.window_ms !== null ? `${toSig(a.window_ms, 3)} ms` : "—";
      tbody.append(h("tr", {},
        h("th", { scope: "row" }, a.axis), h("td", {}, a.method),
        h("td", {}, fmtCi(a.m, a.m_ci)), h("td", {}, fmtCi(a.b, a.b_ci)), h("td", {}, fmtCi(a.k, a.k_ci)),
        h("td", {}, pos), h("td", {}, tw), h("td", {}, fmtPercent(a.vaf_percent)),
        h("td", { class: a.reliable === false ? "bad" : "" }, a.reliable === null ? "—" : a.reliable ? "yes" : "no")));
    }
    const level = r.axes.find((a) => a.ci_level !== null)?.ci_level;
    root.append(h("table", { class: "data ident" },
      h("caption", {}, `Identified therapist impedance (cf. thesis Table 3.1)` + (level ? `, ${Math.round(level * 100)} % confidence intervals` : "")),
      h("thead", {}, h("tr", {}, ...["Axis", "Method", "M (kg)", "B (N·s/m)", "K (N/m)", "Positive fraction", "T_w", "VAF", "Reliable"].map((c) => h("th", { scope: "col" }, c)))),
      tbody));
    const rxId = (r as { prescription_id?: number | null }).prescription_id;
    root.append(h("p", { class: "toolbar" },
      h("a", { href: ctx.api.recordingCsvUrl(id), download: `session-${id}.csv` }, "Download recording (CSV)"), " ",
      s ? h("a", { href: `#/patients/${s.patient_id}/prescriptions` }, rxId ? `Prescription proposed from this session (id ${rxId})` : "Prescriptions of this patient") : null));

    const sw = sweeps(r);
    if (sw.length > 0) {
      root.append(h("h2", {}, "Window sweep of the thesis method (cf. Fig. 3.6 / 4.8)"));
      for (const { axis, points, selected_ms } of sw) {
        const grid = h("div", { class: "plot-grid small sweep", "aria-label": `window sweep, axis ${axis}` });
        root.append(h("h3", {}, `Axis ${axis}` + (selected_ms !== null ? ` — selected T_w ${toSig(selected_ms, 3)} ms (dashed)` : "")), grid);
        const tw = points.map((x) => x.window_ms);
        const pick = (f: (x: SweepPoint) => number | null) => points.map(f);
        const plots: [string, string, (number | null)[]][] = [
          ["All-positive fits", "count", pick((x) => x.count)],
          ["Mean VAF", "%", pick((x) => x.vaf_percent)],
          ["Mean M", "kg", pick((x) => x.m)],
          ["Mean B", "N·s/m", pick((x) => x.b)],
          ["Mean K", "N/m", pick((x) => x.k)],
        ];
        for (const [title, unit, ys] of plots) {
          const box = h("figure", { class: "plot-box", style: `width:${SW}px;height:${SH + 50}px` });
          grid.append(box);
          makePlot(box, {
            width: SW, height: SH, title, xLabel: "T_w (ms)", yLabel: unit, legend: false,
            series: [{ label: title, unit, points: true }], markers: selected_ms !== null ? () => [selected_ms] : undefined,
          }, [tw, ys] as unknown as uPlot.AlignedData);
        }
      }
    } else {
      root.append(h("p", { class: "meta" }, "No window sweep filed for this session (the thesis method found no admissible window)."));
    }

    const fx = r.fit_example;
    if (fx) {
      root.append(h("h2", {}, `Model versus measured force — axis ${fx.axis}, perturbation at ${toSig(fx.onset_s, 4)} s`));
      const w = plotWidth(root, 800);
      const box = h("figure", { class: "plot-box", style: `width:${w}px;height:300px` });
      root.append(box);
      makePlot(box, {
        width: w, height: 250, xLabel: "t (s)", yLabel: "N",
        series: [{ label: "measured", unit: "N" }, { label: "model M ẍ + B ẋ + K x", unit: "N", dash: [6, 3] }],
      }, [fx.t_s, fx.measured_n, fx.model_n]);
    }
  };

  const load = async () => {
    try {
      if (!ctx.sessions.has(id)) ctx.sessions.set(id, await ctx.api.session(id));
      const r = await ctx.api.identification(id);
      // The server files the job's state with the results: pending / done / failed.
      const job = r as unknown as { status?: string; error?: { code: string; message: string } | null };
      if (job.status === "pending") {
        status.show("Identification running on the server — checking again in 3 s…", "ok");
        timer = setTimeout(() => void load(), 3000);
        return;
      }
      if (job.status === "failed") {
        status.show(`Identification failed (${job.error?.code ?? "unknown"}): ${job.error?.message ?? ""}`);
        return;
      }
      render(r);
      status.show("");
    } catch (e) {
      if (e instanceof ApiError && e.status === 404) {
        status.show("No identification filed yet — the job runs when the TIL session ends. Checking again in 3 s…", "ok");
        timer = setTimeout(() => void load(), 3000);
      } else status.show(errorText(e));
    }
  };
  void load();
  return () => { if (timer) clearTimeout(timer); };
};
