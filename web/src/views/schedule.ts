import type { View } from "../app";
import type { Agent, Patient, ScheduleEntry, SessionKind } from "../api";
import { fmtDay, fmtTime, pad2 } from "../model/format";
import { addDays, placeInWeek, startOfWeek } from "../model/week";
import { clear, errorText, h, statusLine } from "../ui/dom";

const FROM_H = 7;
const TO_H = 20;
/** Shortest slot drawn, a share of the column (a 20 min session stays readable). */
const MIN_SLOT = 0.03;
const DAYS = ["Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun"];

export const scheduleView: View = (ctx, root) => {
  let week = startOfWeek(new Date());
  const status = statusLine();
  const title = h("h2", { id: "week-title" });
  const prev = h("button", { type: "button", class: "secondary", "aria-label": "previous week" }, "◀");
  const next = h("button", { type: "button", class: "secondary", "aria-label": "next week" }, "▶");
  const today = h("button", { type: "button", class: "secondary" }, "This week");
  const cal = h("div", { class: "calendar", role: "grid", "aria-labelledby": "week-title" });
  const list = h("ul", { class: "session-list", "aria-label": "sessions this week" });

  const patient = h("select", { id: "s-patient", required: true });
  const task = h("select", { id: "s-task", required: true });
  const kind = h("select", { id: "s-kind" }, h("option", { value: "TIL" }, "TIL (therapist in the loop)"), h("option", { value: "TOOL" }, "TOOL (replay)"));
  const start = h("input", { id: "s-start", type: "datetime-local", required: true });
  const minutes = h("input", { id: "s-min", type: "number", min: 5, max: 720, value: 30, required: true });
  const master = h("select", { id: "s-master" });
  const auto = h("input", { id: "s-auto", type: "checkbox", title: "TOOL only: the server starts it at its time and stops it at its end" });
  const create = h("button", { type: "submit" }, "Schedule");
  const form = h("form", { class: "card inline-form", "aria-labelledby": "new-session" },
    h("h2", { id: "new-session" }, "New session"),
    h("label", { for: "s-patient" }, "Patient"), patient,
    h("label", { for: "s-task" }, "Task"), task,
    h("label", { for: "s-kind" }, "Kind"), kind,
    h("label", { for: "s-start" }, "Start"), start,
    h("label", { for: "s-min" }, "Minutes"), minutes,
    h("label", { for: "s-master" }, "Master agent (TIL)"), master,
    h("label", { for: "s-auto" }, "Automatic (TOOL: runs without you)"), auto, create);
  root.append(h("h1", {}, "Schedule"), h("div", { class: "toolbar" }, prev, today, next, title), status, cal, list, form);
  let agents: Agent[] = [];
  let patients: Patient[] = [];

  const render = (entries: ScheduleEntry[]) => {
    title.textContent = `Week of ${week.toLocaleDateString(undefined, { weekday: "short", day: "numeric", month: "short", year: "numeric" })}`;
    clear(cal);
    clear(list);
    const cols = DAYS.map((d, i) => {
      const date = addDays(week, i);
      const col = h("div", { class: "day", role: "gridcell", "aria-label": `${d} ${date.toLocaleDateString()}` },
        h("div", { class: "day-head" }, `${d} ${date.getDate()}`), h("div", { class: "day-body" }));
      cal.append(col);
      return col.lastElementChild as HTMLElement;
    });
    const placed = placeInWeek(entries, (e) => [new Date(e.scheduled_start), new Date(e.scheduled_end)], week, FROM_H, TO_H, MIN_SLOT);
    for (const p of placed) {
      const e = p.item;
      const link = h("a", {
        class: `slot kind-${e.kind.toLowerCase()} state-${e.state}`,
        href: e.state === "completed" && e.kind === "TIL" ? `#/sessions/${e.session_id}/report` : `#/sessions/${e.session_id}`,
        style: `top:${(p.top * 100).toFixed(2)}%;height:${(Math.max(p.height, MIN_SLOT) * 100).toFixed(2)}%;` +
          `left:calc(${((100 * p.lane) / p.lanes).toFixed(2)}% + 2px);width:calc(${(100 / p.lanes).toFixed(2)}% - 4px);right:auto`,
        title: `${fmtTime(e.scheduled_start)}–${fmtTime(e.scheduled_end)} · ${e.patient_name} · ${e.kind} · ${e.state}`,
      }, `${fmtTime(e.scheduled_start)} ${e.patient_name} ${e.kind}`);
      cols[p.day]?.append(link);
    }
    for (const e of entries) {
      list.append(h("li", {}, h("a", { href: `#/sessions/${e.session_id}` },
        `${fmtDay(e.scheduled_start)} ${fmtTime(e.scheduled_start)}–${fmtTime(e.scheduled_end)} · ${e.patient_name} · ${e.kind} ${e.task.replace(/_/g, " ")} · ${e.state}`)));
    }
  };
  const load = async () => {
    render(await ctx.api.schedule(week, addDays(week, 7)));
  };
  const loadForm = async () => {
    [patients, agents] = await Promise.all([ctx.api.patients(), ctx.api.agents()]);
    clear(patient);
    for (const p of patients) patient.append(h("option", { value: p.id }, p.name));
    clear(task);
    for (const t of ctx.tasks.values()) task.append(h("option", { value: t.code }, /DOF/.test(t.name) ? t.name : `${t.name} (${t.dof}-DOF)`));
    clear(master);
    master.append(h("option", { value: "" }, "—"));
    for (const a of agents.filter((x) => x.role === "master")) master.append(h("option", { value: a.id }, a.name));
    const d = new Date(Date.now() + 3_600_000);
    start.value = `${d.getFullYear()}-${pad2(d.getMonth() + 1)}-${pad2(d.getDate())}T${pad2(d.getHours())}:00`;
  };
  prev.addEventListener("click", () => { week = addDays(week, -7); void load().catch((e) => status.show(errorText(e))); });
  next.addEventListener("click", () => { week = addDays(week, 7); void load().catch((e) => status.show(errorText(e))); });
  today.addEventListener("click", () => { week = startOfWeek(new Date()); void load().catch((e) => status.show(errorText(e))); });
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    create.disabled = true;
    try {
      const pid = Number(patient.value);
      const s = new Date(start.value);
      const e = new Date(s.getTime() + Number(minutes.value) * 60_000);
      const home = agents.find((a) => a.role === "home" && a.patient_id === pid);
      const k = kind.value as SessionKind;
      const created = await ctx.api.createSession({
        patient_id: pid, task: task.value, kind: k,
        scheduled_start: s.toISOString(), scheduled_end: e.toISOString(),
        ...(home ? { home_agent_id: home.id } : {}),
        ...(k === "TIL" && master.value ? { master_agent_id: Number(master.value) } : {}),
        ...(k === "TOOL" && auto.checked ? { auto_start: true } : {}),
      });
      ctx.sessions.set(created.id, created);
      status.show(`Scheduled session ${created.id}.`, "ok");
      await load();
    } catch (e) {
      status.show(errorText(e));
    } finally {
      create.disabled = false;
    }
  });
  void Promise.all([load(), loadForm()]).catch((e) => status.show(errorText(e)));
};
