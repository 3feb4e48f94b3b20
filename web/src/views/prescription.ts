// Prescription: Bode magnitude and phase of Z_d against the reduced M s + B + K/s
// (Fig. 3.7 / 4.11) next to the counterfactual preview (the prescription replayed on the
// patient's recorded hand force: predicted motion, peaks against the limits, the trip; a second
// prescription side by side), passivity, ζ, stability verdicts, approve (with an override reason
// when the preview trips); TOOL validation (Fig. 3.8).

import type { View, Ctx } from "../app";
import { ApiError } from "../api";
import type { Preview, PreviewCandidate, PreviewPeak, PreviewSourceKind, Prescription, StabilityReport, Verdict } from "../api";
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
    renderDetail(ctx, detail, current, sorted, status, () => void load(current.id).catch((e) => status.show(errorText(e))));
  };
  void load().catch((e) => status.show(errorText(e)));
  void renderValidation(ctx, validation, pid).catch((e) => validation.append(h("p", { class: "status error" }, errorText(e))));
};

function renderDetail(ctx: Ctx, root: HTMLElement, p: Prescription, all: Prescription[], status: ReturnType<typeof statusLine>, reload: () => void): void {
  const approve = h("button", { type: "button", disabled: p.status !== "proposed" }, "Approve and dispatch");
  // Shown when the preview trips: the approval then needs the therapist's reason (audit-logged).
  const reason = h("textarea", { class: "override-reason", rows: 2, cols: 50, "aria-label": "override reason",
    placeholder: "The preview trips: why approve it anyway? (audit-logged)" });
  const overrideBox = h("p", { class: "override", hidden: true }, h("span", { class: "badge bad" }, "preview trips"), " ", reason);
  const needOverride = (why: string) => {
    overrideBox.hidden = false;
    const note = overrideBox.querySelector(".override-why") ?? overrideBox.appendChild(h("span", { class: "override-why meta" }));
    note.textContent = ` ${why}`;
  };
  approve.addEventListener("click", async () => {
    const text = reason.value.trim();
    if (!overrideBox.hidden && !text) {
      status.show("The preview of this prescription trips: give an override reason to approve it anyway.");
      reason.focus();
      return;
    }
    approve.disabled = true;
    try {
      await ctx.api.approvePrescription(p.id, overrideBox.hidden ? undefined : text);
      status.show(`Version ${p.version} approved${text && !overrideBox.hidden ? " over its tripping preview (reason logged)" : ""}; the patient's TOOL sessions will replay it.`, "ok");
      reload();
    } catch (e) {
      if (e instanceof ApiError && e.code === "preview_trips") needOverride(e.message);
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
    overrideBox,
  );
  if (p.status === "approved") root.append(toolStarter(ctx, p, status));
  const stab = (p.z_d as { stability?: StabilityReport } | null)?.stability;
  root.append(h("h2", {}, "Stability"));
  if (stab) root.append(verdictTable(stab));
  else root.append(h("p", { class: "meta" }, "No stability report filed with this prescription. ", h("a", { href: "#/workbench" }, "Check it in the workbench")));

  const bode = h("div", { class: "rx-col rx-bode" });
  const preview = h("section", { class: "rx-col rx-preview", "aria-label": "preview" });
  root.append(h("div", { class: "rx-side" }, bode, preview));
  renderPreview(ctx, preview, p, all, (pv) => {
    if (p.status === "proposed" && pv.trips) {
      const t = pv.candidates[0]?.report.trip;
      needOverride(t ? `${t.reason} at ${t.time_s.toFixed(3)} s (${t.detail})` : "");
    }
  });
  bode.append(h("h2", {}, "Frequency response (cf. Fig. 3.7 / 4.11)"));
  for (const a of p.axes) {
    const src = zdSource(p.z_d, a.axis);
    const c = bodeCurves(src, a);
    const grid = h("div", { class: "plot-grid" });
    bode.append(h("h3", {}, `Axis ${a.axis}` + (src ? "" : " (no Z_d filed: reduced model only)")), grid);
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

const PW = 460;
const PH = 180;

/** The preview panel: source and comparison selectors, then one column per candidate (plot of
 *  predicted position vs reference and the hand force, peaks against the limits, the trip). */
function renderPreview(ctx: Ctx, root: HTMLElement, p: Prescription, all: Prescription[], onResult: (pv: Preview) => void): void {
  const source = h("select", { "aria-label": "preview source" },
    h("option", { value: "" }, "default recording"), h("option", { value: "til" }, "TIL session it was learned in"),
    h("option", { value: "last_tool" }, "last TOOL session"));
  const others = all.filter((q) => q.id !== p.id && q.task === p.task);
  const compare = h("select", { "aria-label": "compare with" }, h("option", { value: "" }, "no comparison"),
    others.map((q) => h("option", { value: String(q.id) }, `v${q.version} (${q.status}) ${q.axes.map((a) => `${a.axis}: ${toSig(a.m, 3)}/${toSig(a.b, 3)}/${toSig(a.k, 3)}`).join(", ")}`)));
  const run = h("button", { type: "button" }, "Run preview");
  const out = h("div", { class: "preview-out" });
  root.append(h("h2", {}, "Preview: replay on the recorded hand force"),
    h("p", { class: "toolbar" }, source, " ", compare, " ", run), out);
  const go = async () => {
    run.disabled = true;
    clear(out);
    out.append(h("p", { class: "meta" }, "Replaying on the simulated home robot…"));
    try {
      const kind = source.value as PreviewSourceKind | "";
      const pv = await ctx.api.previewPrescription(p.id, {
        ...(kind ? { source: kind } : {}), ...(compare.value ? { compare_with: Number(compare.value) } : {}),
      });
      clear(out);
      const s = pv.source;
      out.append(h("p", { class: "meta" }, `${s.kind === "til" ? "TIL" : "TOOL"} session ${s.session_id}, ${s.channels.join(", ")}, ` +
        `${toSig(s.duration_s, 3)} s at ${toSig(s.sample_rate_hz, 4)} Hz · replayed in ${toSig(pv.compute_ms, 3)} ms`));
      const cols = h("div", { class: "preview-cols" });
      for (const c of pv.candidates) cols.append(candidateColumn(c));
      out.append(cols);
      onResult(pv);
    } catch (e) {
      clear(out);
      const none = e instanceof ApiError && (e.code === "no_recording" || e.code === "unusable_recording");
      out.append(h("p", { class: none ? "meta" : "status error" }, none ? `No preview: ${e.message}` : errorText(e)));
    } finally {
      run.disabled = false;
    }
  };
  run.addEventListener("click", () => void go());
  void go();
}

function candidateColumn(c: PreviewCandidate): HTMLElement {
  const r = c.report;
  const t = r.trip;
  const col = h("div", { class: "preview-candidate", "data-prescription-id": c.prescription_id },
    h("h3", {}, `v${c.version} · ${c.status} `, h("span", { class: t ? "badge bad" : "badge ok" }, t ? `trips: ${t.reason}` : "no trip")));
  for (const a of r.trace.axes) {
    // Three legend entries take two lines at this width.
    const box = h("figure", { class: "plot-box", style: `width:${PW}px;height:${PH + 84}px` });
    col.append(box);
    makePlot(box, {
      width: PW, height: PH, title: `Axis ${a.axis}: predicted motion and hand force`, xLabel: "t (s)", yLabel: "mm",
      scales: { f: { label: "N", side: 1 } },
      series: [{ label: "position", unit: "mm" }, { label: "reference", unit: "mm", dash: [6, 3] }, { label: "hand force", unit: "N", scale: "f" }],
    }, [r.trace.t_s, a.position_m.map((x) => x * 1e3), a.reference_m.map((x) => x * 1e3), a.force_n]);
  }
  const pk = r.peaks;
  const row = (name: string, q: PreviewPeak, unit: string, scale = 1) => h("tr", {},
    h("th", { scope: "row" }, name), h("td", {}, `${toSig(q.value * scale, 3)} ${unit}`), h("td", {}, `${toSig(q.limit * scale, 3)} ${unit}`),
    h("td", { class: q.share >= 1 ? "bad" : q.share >= 0.8 ? "warn" : "ok" }, `${(q.share * 100).toFixed(0)} %`));
  col.append(
    h("table", { class: "data preview-peaks" }, h("caption", {}, "Peaks against the home robot's limits"),
      h("thead", {}, h("tr", {}, ...["Quantity", "Peak", "Limit", "Share"].map((x) => h("th", { scope: "col" }, x)))),
      h("tbody", {}, row("Displacement", pk.displacement_m, "mm", 1e3), row("Joint speed", pk.velocity_rad_s, "°/s", 180 / Math.PI),
        row("Joint acceleration", pk.accel_rad_s2, "°/s²", 180 / Math.PI), row("Hand force", pk.hand_force_n, "N"))),
    h("p", {}, `Tracking error rms ${toSig(r.tracking_error_m.rms * 1e3, 3)} mm, max ${toSig(r.tracking_error_m.max * 1e3, 3)} mm · ` +
      `reference shaped in ${(r.shaping_share * 100).toFixed(2)} % of the periods` + (r.truncated ? " · recording cut" : "")),
    h("p", { class: t ? "status error preview-trip" : "status ok preview-trip" },
      t ? `Would trip at ${t.time_s.toFixed(3)} s: ${t.reason} (${t.detail}); the robot would stop and hold.` : `No trip over ${toSig(r.duration_s, 3)} s.`),
  );
  return col;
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
