// One patient: progress across sessions (identified M, B, K with their 95 % intervals per TIL
// session; tracking error, peak hand force and pushes per TOOL session; weekly adherence) as
// plots with a table below and a CSV download; the plan (the dose of home practice: weekly
// slots, minutes, validity); their sessions; and the timeline of the therapists' notes, with a
// form to add one.

import type uPlot from "uplot";
import type { View } from "../app";
import { ApiError, type Note, type Plan, type Progress, type Session } from "../api";
import { fmtTime } from "../model/format";
import { errorText, h, statusLine } from "../ui/dom";
import { makePlot } from "../ui/plot";

const DAYS = ["Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun"];
const PW = 420;
const PH = 170;

/** Seconds since the epoch of an RFC 3339 time (uPlot's time axis). */
const secs = (t: string) => Date.parse(t) / 1000;

export const patientView: View = (ctx, root, params) => {
  const id = Number(params[0]);
  const status = statusLine();
  const head = h("h1", {}, `Patient ${id}`);
  const meta = h("p", { class: "meta" });
  const sessions = h("ul", { class: "patient-sessions", "aria-label": "Sessions" });
  const timeline = h("ol", { class: "timeline", "aria-label": "Patient timeline" });
  const text = h("textarea", { id: "n-text", rows: 3, maxlength: 4000, required: true });
  const add = h("button", { type: "submit" }, "Add note");
  const form = h("form", { class: "card inline-form", "aria-labelledby": "new-note" },
    h("h2", { id: "new-note" }, "New note"), h("label", { for: "n-text" }, "Note"), text, add);
  const plots = h("div", { class: "plot-grid progress-plots" });
  const table = h("table", { class: "data progress-table" });
  const csv = h("a", { href: ctx.api.progressCsvUrl(id), download: `patient-${id}-progress.csv` }, "Download CSV");
  const planInfo = h("p", { class: "plan-info" });
  const pTask = h("select", { id: "pl-task" });
  const pMin = h("input", { id: "pl-min", type: "number", min: 5, max: 120, value: 20, required: true });
  const pSlots = h("input", { id: "pl-slots", required: true, placeholder: "Mon 09:00, Thu 17:30", size: 30 });
  const pFrom = h("input", { id: "pl-from", type: "date", required: true });
  const pUntil = h("input", { id: "pl-until", type: "date", required: true });
  const pSave = h("button", { type: "submit" }, "Save plan");
  const planForm = h("form", { class: "card inline-form", "aria-labelledby": "plan-h" },
    h("h2", { id: "plan-h" }, "Plan (home practice, UTC)"),
    h("label", { for: "pl-task" }, "Task"), pTask,
    h("label", { for: "pl-min" }, "Minutes per session"), pMin,
    h("label", { for: "pl-slots" }, "Weekly slots"), pSlots,
    h("label", { for: "pl-from" }, "From"), pFrom,
    h("label", { for: "pl-until" }, "Until"), pUntil, pSave);
  root.append(head, meta, h("p", {}, h("a", { href: `#/patients/${id}/prescriptions` }, "Prescriptions"), " · ", csv), status,
    h("h2", {}, "Progress"), plots, table, planInfo, planForm,
    h("h2", {}, "Sessions"), sessions, h("h2", {}, "Timeline"), timeline, form);

  const showPlan = (p: Plan) => {
    planInfo.textContent = `${p.sessions_per_week} × ${p.minutes_per_session} min a week, ${p.valid_from} – ${p.valid_until}; ` +
      `this week ${p.this_week.done} of ${p.this_week.prescribed} done` +
      (p.created_sessions ? ` · ${p.created_sessions.length} sessions planned, ${p.cancelled_sessions?.length ?? 0} replaced` : "");
    pTask.value = p.task;
    pMin.value = String(p.minutes_per_session);
    pSlots.value = p.slots.map((x) => `${DAYS[x.weekday - 1]} ${x.time}`).join(", ");
    pFrom.value = p.valid_from;
    pUntil.value = p.valid_until;
  };
  const renderProgress = (p: Progress) => {
    plots.replaceChildren();
    const plot = (title: string, yLabel: string, x: number[], series: { label: string; values: (number | null)[]; dash?: number[] }[]) => {
      const box = h("figure", { class: "plot-box", style: `width:${PW}px;height:${PH + 60}px`, "aria-label": title });
      plots.append(box);
      makePlot(box, { width: PW, height: PH, title, time: true, yLabel, series: series.map((s) => ({ label: s.label, unit: yLabel, points: true, dash: s.dash })) },
        [x, ...series.map((s) => s.values)] as unknown as uPlot.AlignedData);
    };
    const tilX = p.til.map((t) => secs(t.started_at));
    for (const [key, unit, name] of [["m", "kg", "M"], ["b", "N·s/m", "B"], ["k", "N/m", "K"]] as const) {
      const axes = [...new Set(p.til.flatMap((t) => t.axes.map((a) => a.axis)))];
      if (!p.til.length) continue;
      plot(`Identified ${name} (95 % interval dashed)`, unit, tilX, axes.flatMap((ax) => {
        const pick = (f: (a: Progress["til"][number]["axes"][number]) => number | null) =>
          p.til.map((t) => { const a = t.axes.find((z) => z.axis === ax); return a ? f(a) : null; });
        const ci = (a: Progress["til"][number]["axes"][number]) => a[`${key}_ci` as "m_ci" | "b_ci" | "k_ci"];
        return [{ label: `${name} ${ax}`, values: pick((a) => a[key]) },
          { label: `${name} ${ax} lo`, values: pick((a) => ci(a)?.lo ?? null), dash: [4, 4] },
          { label: `${name} ${ax} hi`, values: pick((a) => ci(a)?.hi ?? null), dash: [4, 4] }];
      }));
    }
    if (p.tool.length) {
      const x = p.tool.map((t) => secs(t.started_at));
      plot("Tracking error per TOOL session", "mm", x, [
        { label: "rms", values: p.tool.map((t) => (t.tracking_rms_m === null ? null : t.tracking_rms_m * 1000)) },
        { label: "max", values: p.tool.map((t) => (t.tracking_max_m === null ? null : t.tracking_max_m * 1000)) }]);
      plot("Peak hand force per TOOL session", "N", x, [{ label: "peak", values: p.tool.map((t) => t.peak_force_n) }]);
    }
    if (p.weeks.length) {
      plot("Sessions per week: done / prescribed", "sessions", p.weeks.map((w) => secs(w.week_start)), [
        { label: "done", values: p.weeks.map((w) => w.done) }, { label: "prescribed", values: p.weeks.map((w) => w.prescribed), dash: [4, 4] }]);
    }
    const mm = (v: number | null) => (v === null ? "—" : (v * 1000).toFixed(3));
    table.replaceChildren(
      h("caption", {}, "Sessions (TIL: identified impedance; TOOL: practice figures)"),
      h("thead", {}, h("tr", {}, ...["Session", "Started", "Kind", "M (kg)", "B (N·s/m)", "K (N/m)", "Minutes", "Pushes", "Tracking rms / max (mm)", "Peak force (N)", "Safety events"]
        .map((c) => h("th", { scope: "col" }, c)))),
      h("tbody", {},
        ...p.til.map((t) => h("tr", {}, h("td", {}, h("a", { href: `#/sessions/${t.session_id}/report` }, String(t.session_id))), h("td", {}, fmtTime(t.started_at)), h("td", {}, "TIL"),
          ...(["m", "b", "k"] as const).map((k) => h("td", {}, t.axes.map((a) => `${a.axis} ${a[k].toFixed(k === "m" ? 2 : 0)}`).join(", "))),
          h("td", {}, "—"), h("td", {}, "—"), h("td", {}, "—"), h("td", {}, "—"), h("td", {}, "—"))),
        ...p.tool.map((t) => h("tr", {}, h("td", {}, h("a", { href: `#/sessions/${t.session_id}` }, String(t.session_id))), h("td", {}, fmtTime(t.started_at)), h("td", {}, `TOOL (${t.state})`),
          h("td", {}, "—"), h("td", {}, "—"), h("td", {}, "—"), h("td", {}, t.minutes.toFixed(1)), h("td", {}, t.pushes === null ? "—" : String(t.pushes)),
          h("td", {}, `${mm(t.tracking_rms_m)} / ${mm(t.tracking_max_m)}`), h("td", {}, t.peak_force_n === null ? "—" : t.peak_force_n.toFixed(1)), h("td", {}, String(t.safety_events))))));
  };

  const renderNotes = (notes: Note[]) => timeline.replaceChildren(...notes.map((n) => h("li", { "data-note": n.id },
    `${fmtTime(n.created_at)} · ${n.author}${n.session_id !== null ? ` · session ${n.session_id}` : ""} — `, h("span", { class: "note-text" }, n.text))));
  const renderSessions = (all: Session[]) => sessions.replaceChildren(...all.filter((s) => s.patient_id === id)
    .sort((a, b) => a.scheduled_start.localeCompare(b.scheduled_start))
    .map((s) => h("li", {}, h("a", { href: `#/sessions/${s.id}` }, `Session ${s.id}`),
      ` · ${s.kind} ${s.task.replace(/_/g, " ")} · ${fmtTime(s.scheduled_start)} · ${s.state}${s.auto_start ? " · automatic" : ""}` +
      (s.cancel_reason ? ` (${s.cancel_reason})` : s.abort_reason ? ` (${s.abort_reason})` : ""))));
  const load = async () => {
    for (const t of ctx.tasks.values()) pTask.append(h("option", { value: t.code }, t.name));
    const [p, notes, all, progress] = await Promise.all([ctx.api.patient(id), ctx.api.patientNotes(id), ctx.api.sessions(), ctx.api.progress(id)]);
    head.textContent = p.name;
    meta.textContent = `Born ${p.date_of_birth}${p.notes ? ` · ${p.notes}` : ""}`;
    renderNotes(notes);
    renderSessions(all);
    renderProgress(progress);
    try {
      showPlan(await ctx.api.plan(id));
    } catch (e) {
      if (!(e instanceof ApiError && e.status === 404)) throw e;
      planInfo.textContent = "No plan yet.";
    }
  };
  planForm.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    pSave.disabled = true;
    try {
      const slots = pSlots.value.split(",").map((x) => x.trim()).filter(Boolean).map((x) => {
        const [d, time] = x.split(/\s+/);
        return { weekday: DAYS.findIndex((n) => n.toLowerCase() === (d ?? "").slice(0, 3).toLowerCase()) + 1, time: time ?? "" };
      });
      const plan = await ctx.api.putPlan(id, { task: pTask.value, minutes_per_session: Number(pMin.value), slots, valid_from: pFrom.value, valid_until: pUntil.value });
      showPlan(plan);
      status.show("Plan saved.", "ok");
      renderSessions(await ctx.api.sessions());
    } catch (e) {
      status.show(errorText(e));
    } finally {
      pSave.disabled = false;
    }
  });
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    add.disabled = true;
    try {
      await ctx.api.addPatientNote(id, text.value);
      form.reset();
      status.show("Note added.", "ok");
      renderNotes(await ctx.api.patientNotes(id));
    } catch (e) {
      status.show(errorText(e));
    } finally {
      add.disabled = false;
    }
  });
  void load().catch((e) => status.show(errorText(e)));
};
