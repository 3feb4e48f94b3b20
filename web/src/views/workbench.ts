// Stability workbench: edit or load a network and its terminations, run POST /analysis/stability,
// see Llewellyn and series-shunt verdicts, the worst frequency, and the binding condition over
// frequency.

import type { View } from "../app";
import type { StabilityReport } from "../api";
import { toSig } from "../model/format";
import type uPlot from "uplot";
import { bilateralCase, bilateralForm, bindingCondition, curveSeries, PRESETS, type BilateralForm, type TerminationKind } from "../model/stabilitycase";
import { clear, errorText, h, statusLine } from "../ui/dom";
import { makePlot, plotWidth } from "../ui/plot";
import { verdictTable } from "./prescription";

const KINDS: TerminationKind[] = ["passive", "ISP", "OSP", "INP", "ONP", "DNP"];

export const workbenchView: View = (ctx, root) => {
  const status = statusLine();
  const preset = h("select", { id: "wb-preset" }, Object.keys(PRESETS).map((k) => h("option", { value: k }, k)));
  const formBox = h("fieldset", { class: "wb-form" }, h("legend", {}, "Bilateral PEB network"));
  const json = h("textarea", { id: "wb-json", rows: 14, spellcheck: "false", class: "mono" });
  const run = h("button", { type: "submit" }, "Analyse");
  const out = h("section", { class: "wb-out", "aria-live": "polite" });
  const form = h("form", { class: "card" },
    h("label", { for: "wb-preset" }, "Load an example"), preset, formBox,
    h("label", { for: "wb-json" }, "Case JSON (as `lar stability --input`; edit freely for trilateral, impedance-matrix or dfr-1dof networks)"), json, run);
  root.append(h("h1", {}, "Stability workbench"), form, status, out);

  const inputs = new Map<string, HTMLInputElement | HTMLSelectElement>();
  const num = (key: string, label: string, v: number) => {
    const id = `wb-${key.replace(/\./g, "-")}`;
    const el = h("input", { id, type: "number", step: "any", value: v, required: true });
    inputs.set(key, el);
    el.addEventListener("input", syncJson);
    return h("span", { class: "field" }, h("label", { for: id }, label), el);
  };
  function readForm(): BilateralForm {
    const g = (k: string) => Number(inputs.get(k)?.value);
    return {
      master: { m: g("master.m"), b: g("master.b") }, slave: { m: g("slave.m"), b: g("slave.b") },
      gains: { kvm: g("gains.kvm"), kpm: g("gains.kpm"), kvs: g("gains.kvs"), kps: g("gains.kps") },
      terminations: [0, 1].map((i) => ({ kind: inputs.get(`t${i}.kind`)?.value as TerminationKind, value: g(`t${i}.value`) })),
      omega: { min: g("omega.min"), max: g("omega.max"), points: Math.round(g("omega.points")) },
    };
  }
  function syncJson(): void {
    json.value = JSON.stringify(bilateralCase(readForm()), null, 2);
  }
  const showForm = (c: Record<string, unknown>) => {
    json.value = JSON.stringify(c, null, 2);
    const f = bilateralForm(c);
    clear(formBox);
    formBox.append(h("legend", {}, "Bilateral PEB network"));
    inputs.clear();
    if (!f) {
      formBox.append(h("p", { class: "meta" }, "This network is edited as JSON below."));
      return;
    }
    formBox.append(
      h("div", { class: "row" }, num("master.m", "master m (kg)", f.master.m), num("master.b", "master b (N·s/m)", f.master.b),
        num("slave.m", "slave m (kg)", f.slave.m), num("slave.b", "slave b (N·s/m)", f.slave.b)),
      h("div", { class: "row" }, num("gains.kvm", "k_vm", f.gains.kvm), num("gains.kpm", "k_pm", f.gains.kpm),
        num("gains.kvs", "k_vs", f.gains.kvs), num("gains.kps", "k_ps", f.gains.kps)),
      h("div", { class: "row" }, ...f.terminations.flatMap((t, i) => {
        const id = `wb-t${i}-kind`;
        const sel = h("select", { id }, KINDS.map((k) => h("option", { value: k, selected: k === t.kind }, k)));
        inputs.set(`t${i}.kind`, sel);
        sel.addEventListener("change", syncJson);
        return [h("span", { class: "field" }, h("label", { for: id }, `termination ${i + 1}`), sel), num(`t${i}.value`, `excess ${i + 1}`, t.value)];
      })),
      h("div", { class: "row" }, num("omega.min", "ω min (rad/s)", f.omega.min), num("omega.max", "ω max (rad/s)", f.omega.max), num("omega.points", "points", f.omega.points)),
    );
  };
  preset.addEventListener("change", () => showForm(PRESETS[preset.value] ?? {}));
  showForm(PRESETS[preset.value] ?? {});

  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    let c: Record<string, unknown>;
    try {
      c = JSON.parse(json.value) as Record<string, unknown>;
    } catch (e) {
      status.show(`Case JSON: ${String(e)}`);
      return;
    }
    run.disabled = true;
    try {
      const r = await ctx.api.stability(c);
      status.show("");
      render(r);
    } catch (e) {
      status.show(errorText(e));
    } finally {
      run.disabled = false;
    }
  });

  function render(r: StabilityReport): void {
    clear(out);
    out.append(verdictTable(r));
    const bind = bindingCondition(r.series_shunt.conditions);
    const conds = h("tbody");
    for (const c of r.series_shunt.conditions) {
      conds.append(h("tr", { class: c === bind ? "binding" : "" }, h("td", {}, c.name), h("td", { class: c.holds ? "ok" : "bad" }, c.holds ? "holds" : "fails"),
        h("td", {}, toSig(c.min_value, 3)), h("td", {}, toSig(c.worst_omega_rad_s, 3))));
    }
    out.append(h("table", { class: "data" }, h("caption", {}, "Series-shunt conditions (binding one highlighted)"),
      h("thead", {}, h("tr", {}, ...["Condition", "", "Min value", "at ω (rad/s)"].map((x) => h("th", { scope: "col" }, x)))), conds));
    const curve = r.series_shunt.curve ?? r.curve;
    if (curve && bind) {
      const { omega, series, skipped } = curveSeries(curve, bind.name);
      const w = plotWidth(out, 900);
      const box = h("figure", { class: "plot-box", style: `width:${w}px;height:340px`, "aria-label": "conditions over frequency" });
      out.append(h("h2", {}, `Binding condition over frequency: ${bind.name}`), box);
      if (skipped.length) out.append(h("p", { class: "meta" }, `Not plotted (length differs from the grid): ${skipped.join(", ")}`));
      makePlot(box, {
        width: w, height: 280, xLabel: "ω (rad/s)", xLog: true, yLabel: "condition value", yAsinh: 1e-3,
        series: series.map((c) => ({ label: c.binding ? `${c.name} (binding)` : c.name, show: true, dash: c.binding ? undefined : [4, 4] })),
        markers: () => [bind.worst_omega_rad_s],
      }, [omega, ...series.map((c) => c.values)] as unknown as uPlot.AlignedData);
    } else {
      out.append(h("p", { class: "meta" }, "The server's report has no per-frequency curve (older server); the table lists each condition's worst value."));
    }
  }
};
