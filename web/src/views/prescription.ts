// Prescription: Bode magnitude and phase of Z_d against the reduced M s + B + K/s
// (Fig. 3.7 / 4.11), passivity, ζ, stability verdicts, approve; TOOL validation (Fig. 3.8).

import type { View, Ctx } from "../app";
import type { Prescription, StabilityReport, Verdict } from "../api";
import { bodeCurves, dampingRatio, zdSource } from "../model/bode";
import { fmtTime, toSig } from "../model/format";
import { clear, errorText, h, statusLine } from "../ui/dom";
import { makePlot } from "../ui/plot";
import { renderValidationOf } from "./validation";

const BW = 560;
const BH = 200;

export const prescriptionView: View = (ctx, root, params) => {
  const pid = Number(params[0]);
  const status = statusLine();
  const title = h("h1", {}, "Prescriptions");
  const list = h("div", { class: "rx-list", role: "group", "aria-label": "versions" });
  const detail = h("section", { class: "rx-detail" });
  const validation = h("section", { class: "rx-validation" });
  root.append(title, status, list, detail, validation);

  const load = async (selectId?: number) => {
    const [patient, rxs] = await Promise.all([ctx.api.patient(pid), ctx.api.prescriptions(pid)]);
    title.textContent = `Prescriptions — ${patient.name}`;
    clear(list);
    const sorted = [...rxs].sort((a, b) => b.version - a.version);
    const current = sorted.find((p) => p.id === selectId) ?? sorted.find((p) => p.status === "proposed") ?? sorted.find((p) => p.status === "approved") ?? sorted[0];
    for (const p of sorted) {
      const b = h("button", { type: "button", "aria-pressed": String(p === current), class: `tab status-${p.status}` }, `v${p.version} · ${p.task.replace(/_/g, " ")} · ${p.status}`);
      b.addEventListener("click", () => void load(p.id).catch((e) => status.show(errorText(e))));
      list.append(b);
    }
    clear(detail);
    if (!current) {
      detail.append(h("p", {}, "No prescription yet. One is proposed automatically when a TIL session of this patient has been identified."));
      return;
    }
    renderDetail(ctx, detail, current, status, () => void load(current.id).catch((e) => status.show(errorText(e))));
  };
  void load().catch((e) => status.show(errorText(e)));
  void renderValidation(ctx, validation, pid).catch((e) => validation.append(h("p", { class: "status error" }, errorText(e))));
};

function renderDetail(ctx: Ctx, root: HTMLElement, p: Prescription, status: ReturnType<typeof statusLine>, reload: () => void): void {
  const approve = h("button", { type: "button", disabled: p.status !== "proposed" }, "Approve and dispatch");
  approve.addEventListener("click", async () => {
    approve.disabled = true;
    try {
      await ctx.api.approvePrescription(p.id);
      status.show(`Version ${p.version} approved; the patient's TOOL sessions will replay it.`, "ok");
      reload();
    } catch (e) {
      status.show(errorText(e));
      approve.disabled = false;
    }
  });
  const rows = p.axes.map((a) => {
    const z = dampingRatio(a.m, a.b, a.k);
    return h("tr", {}, h("th", { scope: "row" }, a.axis), h("td", {}, toSig(a.m, 4)), h("td", {}, toSig(a.b, 4)), h("td", {}, toSig(a.k, 4)),
      h("td", { class: z >= 0.6 ? "ok" : "bad" }, toSig(z, 3)));
  });
  root.append(
    h("p", { class: "meta" }, `Version ${p.version} · ${p.status} · created ${fmtTime(p.created_at)}` +
      (p.approved_at ? ` · approved ${fmtTime(p.approved_at)}` : "") +
      (p.dispatched_at ? ` · dispatched to agent ${p.dispatched_to} at ${fmtTime(p.dispatched_at)}` : "") +
      (p.source_session_id !== null ? ` · learned in session ${p.source_session_id}` : "")),
    h("table", { class: "data" }, h("caption", {}, "Reduced desired impedance M s + B + K/s"),
      h("thead", {}, h("tr", {}, ...["Axis", "M (kg)", "B (N·s/m)", "K (N/m)", "ζ"].map((c) => h("th", { scope: "col" }, c)))),
      h("tbody", {}, rows)),
    h("p", {}, h("span", { class: p.passive ? "badge ok" : "badge bad" }, p.passive ? "passive" : "NOT passive"), " ",
      h("span", { class: p.zeta_min >= 0.6 ? "badge ok" : "badge bad" }, `ζ_min ${toSig(p.zeta_min, 3)} (≥ 0.6)`), " ", approve),
  );
  if (p.status === "approved") root.append(toolStarter(ctx, p, status));
  const stab = (p.z_d as { stability?: StabilityReport } | null)?.stability;
  root.append(h("h2", {}, "Stability"));
  if (stab) root.append(verdictTable(stab));
  else root.append(h("p", { class: "meta" }, "No stability report filed with this prescription. ", h("a", { href: "#/workbench" }, "Check it in the workbench")));

  root.append(h("h2", {}, "Frequency response (cf. Fig. 3.7 / 4.11)"));
  for (const a of p.axes) {
    const src = zdSource(p.z_d, a.axis);
    const c = bodeCurves(src, a);
    const grid = h("div", { class: "plot-grid" });
    root.append(h("h3", {}, `Axis ${a.axis}` + (src ? "" : " (no Z_d filed: reduced model only)")), grid);
    for (const [t, unit, zd, red] of [["Magnitude", "dB", c.zdMagDb, c.redMagDb], ["Phase", "deg", c.zdPhaseDeg, c.redPhaseDeg]] as const) {
      const box = h("figure", { class: "plot-box", style: `width:${BW}px;height:${BH + 60}px` });
      grid.append(box);
      makePlot(box, {
        width: BW, height: BH, title: `${t} of Z(j2πf)`, xLabel: "f (Hz)", xLog: true, yLabel: unit,
        series: [{ label: "Z_d", unit, points: src?.kind === "sampled" }, { label: "M s + B + K/s", unit, dash: [6, 3] }],
      }, [c.hz, zd.slice(), red.slice()]);
    }
  }
}

/** Buttons to start the patient's scheduled TOOL sessions of this task (they replay the approved
 *  prescription); filled once the sessions are fetched. */
function toolStarter(ctx: Ctx, p: Prescription, status: ReturnType<typeof statusLine>): HTMLElement {
  const box = h("p", { class: "toolbar tool-start" });
  void ctx.refreshSessions().then(() => {
    const due = [...ctx.sessions.values()].filter((s) => s.patient_id === p.patient_id && s.task === p.task && s.kind === "TOOL" && s.state === "scheduled")
      .sort((a, b) => a.scheduled_start.localeCompare(b.scheduled_start));
    const running = [...ctx.sessions.values()].find((s) => s.patient_id === p.patient_id && s.task === p.task && s.kind === "TOOL" && s.state === "running");
    if (running) box.append(h("a", { href: `#/sessions/${running.id}` }, `TOOL session ${running.id} is replaying a prescription`), " ");
    for (const s of due) {
      const b = h("button", { type: "button", "data-session-id": s.id }, `Start TOOL session ${s.id} (scheduled ${fmtTime(s.scheduled_start)})`);
      b.addEventListener("click", async () => {
        b.disabled = true;
        try {
          const r = await ctx.api.startSession(s.id);
          ctx.sessions.set(r.id, r);
          status.show(`TOOL session ${r.id} started: the home agent replays version ${p.version}.`, "ok");
          b.replaceWith(h("a", { href: `#/sessions/${r.id}` }, `TOOL session ${r.id} running`));
        } catch (e) {
          status.show(errorText(e));
          b.disabled = false;
        }
      });
      box.append(b, " ");
    }
  }).catch((e) => status.show(errorText(e)));
  return box;
}

export function verdictTable(r: StabilityReport): HTMLElement {
  const row = (name: string, v: Verdict | null | undefined) => v ? h("tr", {},
    h("th", { scope: "row" }, name), h("td", { class: v.stable ? "ok" : "bad" }, v.stable ? "stable" : "NOT shown stable"),
    h("td", {}, toSig(v.margin, 3)), h("td", {}, `${toSig(v.worst_omega_rad_s, 3)} rad/s (${toSig(v.worst_omega_rad_s / (2 * Math.PI), 3)} Hz)`),
    h("td", {}, v.failed_condition ?? "—")) : null;
  return h("div", {},
    h("table", { class: "data" }, h("caption", {}, "Absolute stability"),
      h("thead", {}, h("tr", {}, ...["Criterion", "Verdict", "Margin", "Worst frequency", "Binding / failed condition"].map((c) => h("th", { scope: "col" }, c)))),
      h("tbody", {}, row("Llewellyn (passive terminations)", r.llewellyn), row("Series-shunt (given terminations)", r.series_shunt),
        row("Series-shunt, consistent branch", r.series_shunt_consistent_branch))),
    r.closed_loop ? h("p", {}, `Closed loop: ${r.closed_loop.stable ? "stable" : "UNSTABLE"} (max Re pole ${toSig(r.closed_loop.max_real_part, 3)})`) : null,
    r.warnings.length ? h("ul", { class: "warnings" }, r.warnings.map((w) => h("li", {}, w))) : null);
}

async function renderValidation(ctx: Ctx, root: HTMLElement, pid: number): Promise<void> {
  const tool = [...(await ctx.api.sessions())].filter((s) => s.patient_id === pid && s.kind === "TOOL" && s.state !== "scheduled")
    .sort((a, b) => (b.started_at ?? "").localeCompare(a.started_at ?? ""))[0];
  root.append(h("h2", {}, "TOOL validation (cf. Fig. 3.8 / 4.12)"));
  if (!tool) {
    root.append(h("p", { class: "meta" }, "No TOOL session of this patient has run yet."));
    return;
  }
  const body = h("div", {});
  root.append(body);
  await renderValidationOf(ctx, body, tool.id);
}
