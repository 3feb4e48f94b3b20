import { isSafeState } from "../api/pending";
// Live session: position, velocity and force per axis (a TIL session's patient side next to the
// therapist's), absorbed energy with detected onsets; a TIL session's live identification;
// start / stop; an e-stop that is always visible (sticky) and reachable with Alt+S.

import type uPlot from "uplot";
import type { View } from "../app";
import type { Session } from "../api";
import { fmtElapsed, fmtFixed, fmtTime } from "../model/format";
import { channelCount, channelIndex } from "../model/livestore";
import { errorText, h, statusLine } from "../ui/dom";
import { attachLive, COLORS, makePlot, type SeriesSpec } from "../ui/plot";
import { renderValidationOf } from "./validation";
import { liveIdentificationPanel, type LiveIdentificationPanel } from "./liveident";

/** The patient (slave) side of a TIL session, per axis: colours apart from the therapist's. */
const SLAVE_COLORS = COLORS.slice(2);

const W = 600;
const H = 190;
const WINDOW_S = 10;

export const sessionView: View = (ctx, root, params) => {
  const id = Number(params[0]);
  const status = statusLine();
  const head = h("h1", {}, `Session ${id}`);
  const meta = h("p", { class: "meta" });
  const startBtn = h("button", { type: "button" }, "Start");
  const stopBtn = h("button", { type: "button", class: "secondary" }, "Stop (completed)");
  const abortBtn = h("button", { type: "button", class: "secondary" }, "Abort…");
  const cancelBtn = h("button", { type: "button", class: "secondary" }, "Cancel session…");
  const timeline = h("ol", { class: "timeline", "aria-label": "Session timeline" });
  const timelineBox = h("section", { class: "session-timeline" }, h("h2", {}, "Timeline"), timeline);
  const estop = h("button", { type: "button", class: "estop big", "aria-keyshortcuts": "Alt+S", title: "E-stop this session (Alt+S)" }, "E-STOP SESSION");
  const resetBtn = h("button", { type: "button", class: "secondary reset-estop", title: "Release the e-stop latched on this session's agents" }, "Reset e-stop");
  const reportLink = h("a", { href: `#/sessions/${id}/report`, hidden: true }, "Identification report");
  const readout = h("p", { class: "readout-row", "aria-live": "off" });
  const plots = h("div", { class: "plot-grid" });
  // the e-stop's own status: relayed to which agents, then the safe state the agent reports
  const estopStatus = h("p", { class: "estop-status", role: "status", "aria-live": "assertive" });
  const validation = h("section", { class: "session-validation", hidden: true });
  const validationBody = h("div", {});
  const validationBtn = h("button", { type: "button", class: "secondary" }, "Refresh validation");
  validation.append(h("h2", {}, "TOOL validation: actual vs model-predicted position (cf. Fig. 3.8)"), validationBtn, validationBody);
  validationBtn.addEventListener("click", () => void renderValidationOf(ctx, validationBody, id));
  root.append(h("div", { class: "sticky-bar" }, head, estop), meta,
    h("div", { class: "toolbar" }, startBtn, stopBtn, abortBtn, cancelBtn, resetBtn, reportLink), status, estopStatus, readout, plots, validation, timelineBox);

  const loadTimeline = () => void ctx.api.sessionEvents(id).then((events) => {
    timeline.replaceChildren(...events.map((e) => h("li", { "data-event": e.event },
      `${fmtTime(e.at)} · ${e.event.replace(/_/g, " ")} · ${e.actor}${e.actor_id !== null ? ` ${e.actor_id}` : ""}` +
      (e.detail ? ` — ${e.detail}` : ""))));
  }).catch((e) => status.show(errorText(e)));

  let session: Session | undefined;
  const show = (s: Session) => {
    session = s;
    ctx.sessions.set(s.id, s);
    meta.textContent = `${s.kind} · ${s.task.replace(/_/g, " ")} · ${s.state}` +
      (s.started_at ? ` · started ${fmtTime(s.started_at)}` : ` · scheduled ${fmtTime(s.scheduled_start)}`) +
      (s.abort_reason ? ` · aborted: ${s.abort_reason}` : "") +
      (s.cancel_reason ? ` · cancelled: ${s.cancel_reason}` : "") +
      (s.auto_start ? " · automatic (started and stopped by the scheduler)" : "");
    startBtn.disabled = cancelBtn.disabled = s.state !== "scheduled";
    stopBtn.disabled = abortBtn.disabled = s.state !== "running";
    reportLink.hidden = !(s.kind === "TIL" && s.state === "completed");
  };

  const act = async (f: () => Promise<Session>, done: string) => {
    try {
      show(await f());
      status.show(done, "ok");
      loadTimeline();
    } catch (e) {
      status.show(errorText(e));
    }
  };
  startBtn.addEventListener("click", () => void act(() => ctx.api.startSession(id), "Started."));
  stopBtn.addEventListener("click", () => void act(() => ctx.api.stopSession(id, { outcome: "completed" }), "Stopped."));
  abortBtn.addEventListener("click", () => {
    const reason = prompt("Reason for aborting the session");
    if (reason) void act(() => ctx.api.stopSession(id, { outcome: "aborted", reason }), "Aborted.");
  });
  cancelBtn.addEventListener("click", () => {
    const reason = prompt("Reason for cancelling the session");
    if (reason) void act(() => ctx.api.cancelSession(id, reason), "Cancelled.");
  });
  const showSafe = (agent: number, state: string) => {
    estopStatus.dataset.state = "safe";
    estopStatus.textContent = `Agent ${agent} reports ${state}: the robot is in its safe state.`;
  };
  let estopAgents: number[] = [];
  const reportedSinceEstop = new Set<number>();
  const doEstop = () => void (async () => {
    reportedSinceEstop.clear();
    estopStatus.dataset.state = "sending";
    estopStatus.textContent = "E-stop: sending…";
    try {
      const r = await ctx.api.estop(id);
      estopAgents = r.delivered_to;
      // the agent's safe-state report can arrive on the live socket before this reply does
      const answered = r.delivered_to.find((a) => reportedSinceEstop.has(a));
      if (answered !== undefined) {
        showSafe(answered, ctx.store.agents.get(answered)?.state ?? "safe_stop");
        return;
      }
      estopStatus.dataset.state = r.delivered_to.length ? "relayed" : "offline";
      estopStatus.textContent = r.delivered_to.length
        ? `E-stop sent to agent(s) ${r.delivered_to.join(", ")}; waiting for the safe state.`
        : `E-stop: no agent of this session is online (offline agents hold their own safe state).`;
      // an agent already in its safe state (an earlier trip) does not report it again
      for (const a of r.delivered_to) {
        const st = ctx.store.agents.get(a)?.state;
        if (estopStatus.dataset.state === "relayed" && isSafeState(st) && !reportedSinceEstop.has(a)) {
          estopStatus.dataset.state = "already-safe";
          estopStatus.textContent = `E-stop latched on agent ${a}, which was already in its safe state (${st}).`;
        }
      }
    } catch (e) {
      estopStatus.dataset.state = "failed";
      estopStatus.textContent = `E-stop failed: ${errorText(e)}`;
    }
  })();
  estop.addEventListener("click", doEstop);
  resetBtn.addEventListener("click", () => void (async () => {
    try {
      const r = await ctx.api.resetEstop(id);
      estopAgents = [];
      estopStatus.dataset.state = "reset";
      estopStatus.textContent = r.delivered_to.length ? `E-stop reset sent to agent(s) ${r.delivered_to.join(", ")}.` : "E-stop reset: no agent of this session is online.";
    } catch (e) {
      estopStatus.textContent = `E-stop reset failed: ${errorText(e)}`;
    }
  })());
  const onKey = (ev: KeyboardEvent) => {
    if (ev.altKey && (ev.key === "s" || ev.key === "S")) {
      ev.preventDefault();
      doEstop();
    }
  };
  document.addEventListener("keydown", onKey);

  const buildPlots = () => {
    const stream = ctx.store.stream(id);
    const axes = stream.axes;
    const e = channelIndex(axes, "energy");
    // TIL: the master's upload carries the patient (slave) side too, plotted next to the therapist's.
    const til = session?.kind === "TIL";
    const only = (pick: (c: number) => boolean, unit: string): SeriesSpec[] => Array.from({ length: channelCount(axes) }, (_, c) => {
      const slaveAxis = c > e ? axes[Math.floor((c - e - 1) / 2)] : undefined;
      return {
        label: c === e ? "E" : slaveAxis !== undefined ? `${(c - e - 1) % 2 ? "F" : ""}${slaveAxis} patient` : `${["", "v", "F"][c % 3]}${axes[Math.floor(c / 3)]}`,
        unit, show: pick(c),
        color: slaveAxis !== undefined ? SLAVE_COLORS[axes.indexOf(slaveAxis) % SLAVE_COLORS.length] : COLORS[Math.floor(c / 3) % COLORS.length],
      };
    });
    // Positions and velocities are kept in SI (m, m/s) and shown in mm, mm/s: a push is a few mm.
    const kinds: [string, "position" | "velocity" | "force", string, number][] = [["Position", "position", "mm", 1e3], ["Velocity", "velocity", "mm/s", 1e3], [til ? "Force (therapist hand, patient side)" : "Hand force", "force", "N", 1]];
    for (const [title, kind, unit, tickScale] of kinds) {
      const box = h("figure", { class: "plot-box", style: `width:${W}px;height:${H + 60}px`, "aria-label": `${title} per axis` });
      plots.append(box);
      const idx = new Set(axes.map((a) => channelIndex(axes, kind, a)));
      const slaveKind = kind === "position" ? "slave_position" : kind === "force" ? "slave_force" : null;
      if (til && slaveKind) for (const a of axes) idx.add(channelIndex(axes, slaveKind, a));
      attachLive(makePlot(box, { width: W, height: H, title, xLabel: "t (s)", yLabel: unit, yTickScale: tickScale, series: only((c) => idx.has(c), unit) }, stream.ring.view() as unknown as uPlot.AlignedData), stream.ring, WINDOW_S);
    }
    const ebox = h("figure", { class: "plot-box", style: `width:${W}px;height:${H + 60}px`, "aria-label": "absorbed energy with perturbation onsets" });
    plots.append(ebox);
    attachLive(makePlot(ebox, {
      width: W, height: H, title: til ? "Absorbed energy (onsets dashed)" : "Absorbed energy", xLabel: "t (s)", yLabel: "J",
      series: only((c) => c === e, "J"), markers: () => stream.onsets,
    }, stream.ring.view() as unknown as uPlot.AlignedData), stream.ring, WINDOW_S);
    return stream;
  };

  let stream: ReturnType<typeof buildPlots> | undefined;
  let ident: LiveIdentificationPanel | undefined;
  const unsub = ctx.store.subscribe((m) => {
    if (m.type === "identification" && m.estimate.session_id === id) {
      if (!ident) {
        ident = liveIdentificationPanel();
        plots.before(ident.root);
      }
      ident.add(m.estimate);
    }
    if (m.type === "session" && m.session.id === id) {
      show(m.session);
      loadTimeline();
    }
    if (m.type === "safety" && m.event.session_id === id) status.show(`Safety: ${m.event.kind} — ${m.event.message}`);
    if (m.type === "agent" && session && (m.agent_id === session.home_agent_id || m.agent_id === session.master_agent_id) && m.state) {
      // Red when something is wrong: the agent offline, or in its safe state without an e-stop
      // from here (a trip); idle, ready, running and stopped are the normal course.
      const asked = estopAgents.includes(m.agent_id) || estopStatus.dataset.state === "sending";
      status.show(`Agent ${m.agent_id}: ${m.online ? "online" : "offline"}, ${m.state}`, !m.online || (isSafeState(m.state) && !asked) ? "error" : "ok");
      if (isSafeState(m.state) && asked) {
        reportedSinceEstop.add(m.agent_id);
        showSafe(m.agent_id, m.state);
      }
    }
  });
  const tick = setInterval(() => {
    if (!stream) return;
    const axes = stream.axes;
    const parts = axes.map((a) =>
      `${a}: ${fmtFixed(stream!.ring.last(channelIndex(axes, "position", a)) * 1000, 1)} mm, ` +
      `${fmtFixed(stream!.ring.last(channelIndex(axes, "velocity", a)) * 1000, 0)} mm/s, ` +
      `${fmtFixed(stream!.ring.last(channelIndex(axes, "force", a)), 2)} N`);
    readout.textContent = `t ${fmtElapsed(stream.ring.lastTime())} · ${parts.join(" · ")} · E ${fmtFixed(stream.ring.last(channelIndex(axes, "energy")), 3)} J` +
      (session?.kind === "TIL" ? ` · onsets ${stream.onsetCount}` : "");
  }, 250);

  void ctx.api.session(id).then((s) => {
    show(s);
    loadTimeline();
    stream = buildPlots();
    if (s.kind === "TIL" && s.state !== "scheduled") {
      // A page opened mid-session (or after it) gets the estimates so far.
      void ctx.api.liveIdentification(id).then((hist) => {
        if (!hist.estimates.length) return;
        if (!ident) {
          ident = liveIdentificationPanel();
          plots.before(ident.root);
        }
        for (const e of hist.estimates) ident.add(e);
      }).catch(() => undefined);
    }
    if (s.kind === "TOOL" && s.state !== "scheduled") {
      validation.hidden = false;
      void renderValidationOf(ctx, validationBody, id);
    }
  }).catch((e) => status.show(errorText(e)));
  return () => {
    unsub();
    clearInterval(tick);
    document.removeEventListener("keydown", onKey);
  };
};
