// Safety alerts, shown under the header on every page (a TOOL patient's event must reach the
// therapist while they are in a TIL session view). Each needs acknowledging; the ack goes to
// the server, so every open dashboard of the therapist clears it.

import type { Ctx } from "../app";
import { fmtTime } from "../model/format";
import { clear, errorText, h } from "./dom";

export function alertsBar(ctx: Ctx): HTMLElement {
  const bar = h("section", { class: "alerts", "aria-label": "safety alerts", "aria-live": "assertive" });
  const render = () => {
    clear(bar);
    const events = [...ctx.store.alerts.values()].sort((a, b) => b.at.localeCompare(a.at));
    for (const ev of events) {
      const ack = h("button", { type: "button" }, "Acknowledge");
      const msg = h("span", { class: "ack-error" });
      ack.addEventListener("click", async () => {
        ack.disabled = true;
        try {
          // Events that came only over the live view carry a local id (< 0): the server has
          // no acknowledgement route for them, so they are dismissed on this dashboard only.
          if (ev.id > 0) await ctx.api.acknowledge(ev.id);
          ctx.store.acknowledged(ev.id);
          render();
        } catch (e) {
          msg.textContent = errorText(e);
          ack.disabled = false;
        }
      });
      const s = ev.session_id !== null ? ctx.sessions.get(ev.session_id) : undefined;
      bar.append(h("div", { class: "alert", role: "alert" },
        h("strong", {}, ev.kind.replace(/_/g, " ")),
        s ? h("a", { href: `#/sessions/${s.id}` }, `session ${s.id} (${s.kind})`) : null,
        h("span", {}, ev.message), h("time", { datetime: ev.at }, fmtTime(ev.at)), msg, ack));
    }
  };
  ctx.store.subscribe((m) => {
    if (m.type === "safety" || m.type === "snapshot") render();
  });
  return Object.assign(bar, { render });
}

/** Fetch the unacknowledged events (raised before this page opened) into the store. */
export async function loadAlerts(ctx: Ctx): Promise<void> {
  try {
    for (const e of await ctx.api.safetyEvents(true)) if (!e.acknowledged) ctx.store.alerts.set(e.id, e);
  } catch {
    // a server without the list route still delivers alerts live
  }
}
