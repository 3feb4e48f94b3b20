// One patient: their sessions (state, automatic or not) and the timeline of the therapists'
// notes on the patient and on their sessions (append-only), with a form to add a note.

import type { View } from "../app";
import type { Note, Session } from "../api";
import { fmtTime } from "../model/format";
import { errorText, h, statusLine } from "../ui/dom";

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
  root.append(head, meta, h("p", {}, h("a", { href: `#/patients/${id}/prescriptions` }, "Prescriptions")), status,
    h("h2", {}, "Sessions"), sessions, h("h2", {}, "Timeline"), timeline, form);

  const renderNotes = (notes: Note[]) => timeline.replaceChildren(...notes.map((n) => h("li", { "data-note": n.id },
    `${fmtTime(n.created_at)} · ${n.author}${n.session_id !== null ? ` · session ${n.session_id}` : ""} — `, h("span", { class: "note-text" }, n.text))));
  const renderSessions = (all: Session[]) => sessions.replaceChildren(...all.filter((s) => s.patient_id === id)
    .sort((a, b) => a.scheduled_start.localeCompare(b.scheduled_start))
    .map((s) => h("li", {}, h("a", { href: `#/sessions/${s.id}` }, `Session ${s.id}`),
      ` · ${s.kind} ${s.task.replace(/_/g, " ")} · ${fmtTime(s.scheduled_start)} · ${s.state}${s.auto_start ? " · automatic" : ""}` +
      (s.cancel_reason ? ` (${s.cancel_reason})` : s.abort_reason ? ` (${s.abort_reason})` : ""))));
  const load = async () => {
    const [p, notes, all] = await Promise.all([ctx.api.patient(id), ctx.api.patientNotes(id), ctx.api.sessions()]);
    head.textContent = p.name;
    meta.textContent = `Born ${p.date_of_birth}${p.notes ? ` · ${p.notes}` : ""}`;
    renderNotes(notes);
    renderSessions(all);
  };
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
