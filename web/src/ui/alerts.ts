// Safety alerts, shown under the header on every page (a TOOL patient's event must reach the
// therapist while they are in a TIL session view), the board included. Each needs
// acknowledging; the ack goes to the server (POST /safety-events/{id}/ack), so every open
// dashboard of the therapist clears it. Keyboard: every alert's button is a real <button>
// (Tab / Enter / Space); Alt+A focuses the newest alert's button; after an ack the focus moves
// to the next alert (or back to the page), never lost. The list floats in a fixed box at the
// bottom right, oldest first, so arriving alerts never shift the page or each other.

import type { Ctx } from "../app";
import { ApiError } from "../api";
import type { SafetyEvent } from "../api/pending";
import { fmtTime } from "../model/format";
import { clear, errorText, h } from "./dom";

/** Oldest first: a new alert is appended below the others, so none of them moves when it
 *  arrives (no layout shift under the therapist's pointer). */
export function sortAlerts(events: Iterable<SafetyEvent>): SafetyEvent[] {
  return [...events].sort((a, b) => a.at.localeCompare(b.at) || a.id - b.id);
}

/** What an acknowledgement attempt means for the alert: cleared (acknowledged now or already,
 *  409), dismissed locally (the server has no such event or route: 404, or a live-only event),
 *  or kept with an error. */
export function ackOutcome(eventId: number, error: unknown): "cleared" | "local" | "error" {
  if (eventId < 0) return "local";
  if (error === null) return "cleared";
  if (error instanceof ApiError && error.status === 409) return "cleared";
  if (error instanceof ApiError && error.status === 404) return "local";
  return "error";
}

export function alertsBar(ctx: Ctx): HTMLElement & { render(): void } {
  const bar = h("section", { class: "alerts", "aria-label": "safety alerts" });
  // a separate live region, so re-rendering the list does not re-announce every alert
  const announce = h("p", { class: "sr-only", role: "status", "aria-live": "assertive" });
  const list = h("div", { class: "alert-list" });
  bar.append(announce, list);
  let known = new Set<number>();

  const render = () => {
    const hadFocus = list.contains(document.activeElement);
    clear(list);
    const events = sortAlerts(ctx.store.alerts.values());
    const fresh = events.filter((e) => !known.has(e.id));
    known = new Set(events.map((e) => e.id));
    if (fresh[0]) announce.textContent = `Safety event: ${fresh[0].kind.replace(/_/g, " ")}. ${fresh[0].message}`;
    bar.hidden = events.length === 0;
    events.forEach((ev, i) => {
      const s = ev.session_id !== null ? ctx.sessions.get(ev.session_id) : undefined;
      const what = `${ev.kind.replace(/_/g, " ")}${s ? ` in session ${s.id}` : ""}`;
      const ack = h("button", { type: "button", class: "ack", "data-event-id": ev.id, "aria-label": `Acknowledge ${what}` }, "Acknowledge");
      const msg = h("span", { class: "ack-error" });
      ack.addEventListener("click", async () => {
        ack.disabled = true;
        let err: unknown = null;
        try {
          if (ev.id > 0) await ctx.api.acknowledge(ev.id);
        } catch (e) {
          err = e;
        }
        const outcome = ackOutcome(ev.id, err);
        if (outcome === "error") {
          msg.textContent = errorText(err);
          ack.disabled = false;
          ack.focus();
          return;
        }
        ctx.store.acknowledged(ev.id);
        announce.textContent = outcome === "local"
          ? `Dismissed on this dashboard (the server has no acknowledgement for this event).`
          : `Acknowledged: ${what}.`;
        render();
        const next = list.querySelectorAll<HTMLButtonElement>("button.ack")[Math.min(i, list.querySelectorAll("button.ack").length - 1)];
        if (next) next.focus();
        else document.getElementById("main")?.focus({ preventScroll: true });
      });
      const patient = ev.patient_id ?? s?.patient_id;
      list.append(h("div", { class: "alert", "data-event-id": ev.id },
        h("strong", {}, ev.kind.replace(/_/g, " ")),
        s ? h("a", { href: `#/sessions/${s.id}` }, `session ${s.id} (${s.kind})`) : null,
        patient !== undefined && patient !== null ? h("a", { href: `#/patients/${patient}/prescriptions` }, `patient ${patient}`) : null,
        h("span", {}, ev.message), h("time", { datetime: ev.at }, fmtTime(ev.at)), msg, ack));
    });
    if (hadFocus && !list.contains(document.activeElement)) list.querySelector<HTMLButtonElement>("button.ack")?.focus();
  };
  ctx.store.subscribe((m) => {
    if (m.type === "safety" || m.type === "snapshot") render();
  });
  document.addEventListener("keydown", (ev) => {
    if (ev.altKey && (ev.key === "a" || ev.key === "A")) {
      const all = list.querySelectorAll<HTMLButtonElement>("button.ack");
      const newest = all[all.length - 1];
      if (newest) {
        ev.preventDefault();
        newest.focus();
      }
    }
  });
  render();
  return Object.assign(bar, { render });
}

/** Fetch the unacknowledged events (raised before this page opened) into the store. Returns
 *  false when the server has no list route (404): alerts then arrive live only. */
export async function loadAlerts(ctx: Ctx): Promise<boolean> {
  try {
    for (const e of await ctx.api.safetyEvents({ unacknowledged: true, limit: 200 })) if (!e.acknowledged) ctx.store.alerts.set(e.id, e);
    return true;
  } catch (e) {
    if (!(e instanceof ApiError && e.status === 404)) console.warn(`safety events: ${errorText(e)}`);
    return false;
  }
}
