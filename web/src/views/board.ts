// The time-sharing board: one tile per patient with a running or scheduled session.

import type uPlot from "uplot";
import type { View, Ctx } from "../app";
import type { Prescription, ScheduleEntry } from "../api";
import { agentLinkText, linkQuality, fmtFixed, fmtTime, toSig } from "../model/format";
import { channelCount, channelIndex } from "../model/livestore";
import { boardSessions } from "../model/week";
import { clear, errorText, h, statusLine } from "../ui/dom";
import { attachLive, detachLive, makePlot, type LivePlot } from "../ui/plot";

const TILE_PLOT_W = 360;
const TILE_PLOT_H = 140;

export const boardView: View = (ctx, root) => {
  const status = statusLine();
  const grid = h("section", { class: "tiles", "aria-label": "patients" });
  root.append(h("h1", {}, "Board"), status, grid);
  const plots: LivePlot[] = [];
  const prescriptions = new Map<number, Prescription | null>();
  const tileUpdaters: (() => void)[] = [];
  let disposed = false;

  const load = async () => {
    const now = Date.now();
    const entries = await ctx.api.schedule(new Date(now - 12 * 3_600_000), new Date(now + 7 * 24 * 3_600_000));
    const tiles = boardSessions(entries);
    if (tiles.some((t) => !ctx.sessions.has(t.session_id))) await ctx.refreshSessions();
    await Promise.all(tiles.map(async (t) => {
      if (prescriptions.has(t.patient_id)) return;
      const list = await ctx.api.prescriptions(t.patient_id);
      prescriptions.set(t.patient_id, list.find((p) => p.status === "approved") ?? list.find((p) => p.status === "proposed") ?? null);
    }));
    if (disposed) return;
    for (const lp of plots.splice(0)) detachLive(lp);
    clear(grid);
    tileUpdaters.length = 0;
    if (tiles.length === 0) grid.append(h("p", {}, "No running or scheduled sessions. ", h("a", { href: "#/schedule" }, "Schedule one")));
    for (const t of tiles) grid.append(tile(ctx, t, prescriptions.get(t.patient_id) ?? null, tileUpdaters, plots));
  };

  const unsub = ctx.store.subscribe((m) => {
    if (m.type === "session") prescriptions.delete(m.session.patient_id);
    if (m.type === "session") reload();
    if (m.type === "agent" || m.type === "session" || m.type === "safety" || m.type === "snapshot") for (const f of tileUpdaters) f();
  });
  // numeric readouts at 4 Hz (text changes are cheap but need no 60 fps)
  const readouts = setInterval(() => { for (const f of tileUpdaters) f(); }, 250);
  // reloads run one after another (several session changes can arrive together)
  let chain = Promise.resolve();
  function reload(): void {
    chain = chain.then(load).catch((e) => status.show(errorText(e)));
  }
  reload();
  return () => {
    disposed = true;
    for (const lp of plots.splice(0)) detachLive(lp);
    unsub();
    clearInterval(readouts);
  };
};

function tile(ctx: Ctx, e: ScheduleEntry, rx: Prescription | null, updaters: (() => void)[], plots: LivePlot[]): HTMLElement {
  const running = e.state === "running";
  const phase = running ? e.kind : "idle";
  const agentEl = h("span", { class: "agent" });
  const badge = h("a", { class: "alert-badge", href: `#/sessions/${e.session_id}`, hidden: true });
  const forceEl = h("span", { class: "readout" });
  const posEl = h("span", { class: "readout" });
  const plotBox = h("div", { class: "plot-box", style: `width:${TILE_PLOT_W}px;height:${TILE_PLOT_H}px` });
  const axes = ctx.tasks.get(e.task)?.axes ?? ["y"];
  const axis = axes[axes.length - 1] ?? "y";
  const el = h("article", { class: `tile phase-${phase.toLowerCase()}`, "aria-label": `${e.patient_name}, ${phase}` },
    h("header", {},
      h("h2", {}, h("a", { href: `#/sessions/${e.session_id}` }, e.patient_name), badge),
      h("span", { class: `phase phase-${phase.toLowerCase()}` }, phase)),
    h("p", { class: "meta" }, `${e.task.replace(/_/g, " ")} · ${e.kind} ${running ? "running" : `at ${fmtTime(e.scheduled_start)}`}`),
    h("p", { class: "meta" }, agentEl),
    plotBox,
    h("p", { class: "meta" }, h("span", { class: "key force" }, `F${axis} `), forceEl, " · ", h("span", { class: "key pos" }, `${axis} `), posEl),
    h("p", { class: "meta rx" }, rx
      ? [`Rx v${rx.version} (${rx.status}) `, ...rx.axes.map((a) => `${a.axis}: M ${toSig(a.m, 3)} kg, B ${toSig(a.b, 3)} N·s/m, K ${toSig(a.k, 3)} N/m `),
        h("a", { href: `#/patients/${e.patient_id}/prescriptions` }, "view")]
      : ["No prescription yet ", h("a", { href: `#/patients/${e.patient_id}/prescriptions` }, "prescriptions")]),
  );
  const stream = running ? ctx.store.stream(e.session_id) : null;
  if (stream) {
    const sAxes = stream.axes;
    const fi = channelIndex(sAxes, "force", sAxes.includes(axis) ? axis : sAxes[0]);
    const pi = channelIndex(sAxes, "position", sAxes.includes(axis) ? axis : sAxes[0]);
    // uPlot series select ring channels: map [t, ...all] to [t, force, position] via a view ring
    const plot = makePlot(plotBox, {
      width: TILE_PLOT_W, height: TILE_PLOT_H, legend: false,
      series: stream.ring.channels > 0 ? allSeries(sAxes, fi, pi) : [],
      scales: { pos: { label: "mm", side: 1, tickScale: 1e3 } }, yLabel: "N",
    }, stream.ring.view() as unknown as uPlot.AlignedData);
    plots.push(attachLive(plot, stream.ring, 10));
  } else {
    plotBox.append(h("p", { class: "placeholder" }, "Not running"));
  }
  const update = () => {
    const hid = e.home_agent_id;
    const st = hid !== null ? ctx.store.agents.get(hid) : undefined;
    if (!st) agentEl.textContent = hid === null ? "no home agent" : "home agent: status unknown";
    else {
      const q = linkQuality(st.rtt_ms, st.loss_percent);
      agentEl.textContent = agentLinkText("home agent", st);
      agentEl.title = agentEl.textContent;
      agentEl.className = `agent ${st.online ? "online" : "offline"} q-${q}`;
    }
    const open = unacknowledgedFor(ctx, e);
    badge.hidden = open === 0;
    badge.textContent = open === 1 ? "1 alert" : `${open} alerts`;
    badge.setAttribute("aria-label", `${open} unacknowledged safety event(s)`);
    if (stream) {
      el.dataset.samples = String(stream.received);
      const sAxes = stream.axes;
      const a = sAxes.includes(axis) ? axis : (sAxes[0] ?? "y");
      forceEl.textContent = `${fmtFixed(stream.ring.last(channelIndex(sAxes, "force", a)), 2)} N`;
      posEl.textContent = `${fmtFixed(stream.ring.last(channelIndex(sAxes, "position", a)) * 1000, 1)} mm`;
    } else {
      forceEl.textContent = "— N";
      posEl.textContent = "— mm";
    }
  };
  update();
  updaters.push(update);
  return el;
}

/** Unacknowledged safety events of the tile's session or patient. */
function unacknowledgedFor(ctx: Ctx, e: ScheduleEntry): number {
  let n = 0;
  for (const ev of ctx.store.alerts.values()) {
    if (ev.session_id === e.session_id || (ev.patient_id !== undefined && ev.patient_id !== null && ev.patient_id === e.patient_id)) n++;
  }
  return n;
}

/** Series for every ring channel, showing only force `fi` and position `pi` (others hidden). */
function allSeries(axes: readonly string[], fi: number, pi: number) {
  const e = channelIndex(axes, "energy");
  return Array.from({ length: channelCount(axes) }, (_, c) => {
    const a = axes[Math.floor(c / 3)] ?? "";
    const kind = ["", "v", "F"][c % 3];
    return {
      label: c === e ? "E" : c > e ? `slave ${c}` : `${kind}${a}`,
      unit: c === fi ? "N" : c === pi ? "mm" : undefined,
      scale: c === pi ? "pos" : c === fi ? "y" : "hidden",
      color: c === fi ? "#d14b1f" : "#1f6fd1",
      show: c === fi || c === pi,
    };
  });
}
