import type { View } from "../app";
import type { Agent, Patient } from "../api";
import { clear, errorText, h, statusLine } from "../ui/dom";

export const patientsView: View = (ctx, root) => {
  const status = statusLine();
  const tbody = h("tbody");
  const table = h("table", { class: "data" },
    h("caption", {}, "Your patients"),
    h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Name"), h("th", { scope: "col" }, "Date of birth"),
      h("th", { scope: "col" }, "Home agent"), h("th", { scope: "col" }, "Notes"), h("th", { scope: "col" }, "Prescriptions"))),
    tbody);
  const name = h("input", { id: "p-name", name: "name", required: true, maxlength: 200 });
  const dob = h("input", { id: "p-dob", name: "date_of_birth", type: "date", required: true });
  const notes = h("textarea", { id: "p-notes", name: "notes", rows: 2, maxlength: 10000 });
  const add = h("button", { type: "submit" }, "Add patient");
  const form = h("form", { class: "card inline-form", "aria-labelledby": "new-patient" },
    h("h2", { id: "new-patient" }, "New patient"),
    h("label", { for: "p-name" }, "Name"), name,
    h("label", { for: "p-dob" }, "Date of birth"), dob,
    h("label", { for: "p-notes" }, "Notes"), notes, add);
  root.append(h("h1", {}, "Patients"), status, table, form);

  const render = (patients: Patient[], agents: Agent[]) => {
    clear(tbody);
    for (const p of patients) {
      const home = agents.filter((a) => a.role === "home" && a.patient_id === p.id);
      tbody.append(h("tr", {},
        h("td", {}, h("a", { href: `#/patients/${p.id}` }, p.name)), h("td", {}, p.date_of_birth),
        h("td", {}, home.map((a) => a.name).join(", ") || "—"),
        h("td", { class: "notes" }, p.notes),
        h("td", {}, h("a", { href: `#/patients/${p.id}/prescriptions` }, "open"))));
    }
  };
  const load = async () => {
    const [p, a] = await Promise.all([ctx.api.patients(), ctx.api.agents()]);
    render(p, a);
  };
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    add.disabled = true;
    try {
      const p = await ctx.api.createPatient({ name: name.value.trim(), date_of_birth: dob.value, notes: notes.value });
      status.show(`Added ${p.name}.`, "ok");
      form.reset();
      await load();
    } catch (e) {
      status.show(errorText(e));
    } finally {
      add.disabled = false;
    }
  });
  void load().catch((e) => status.show(errorText(e)));
};
