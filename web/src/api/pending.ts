// Shapes of the API that is NOT yet on main: the live view websocket, the analysis endpoints,
// the identification window sweep, e-stop and safety-event acknowledgement. They are the
// dashboard's assumptions, listed in web/README.md ("API assumptions") so the server can match
// them; when the server's final shapes differ, this file (and live.ts) is what changes.

import type { Session } from "./types";

// ---------------------------------------------------------------- live view (/api/v1/live/ws)

/** Decimated telemetry (≤ 100 Hz per signal) of one running session. `t_s` is seconds since
 *  the session started; every array in `signals` has the length of `t_s`. Signal names follow
 *  `signalName` below. */
export interface LiveTelemetry {
  type: "telemetry"; session_id: number; agent_id?: number; t_s: number[]; signals: Record<string, number[]>;
}
export interface LiveSessionChange { type: "session"; session: Session }
/** A safety event as the dashboard keeps it (built from the server's record by
 *  `safetyEventFromServer`, or from a live `safety_event` frame). `id` < 0: a live-only event
 *  without a server id (older server), dismissed locally. */
export interface SafetyEvent {
  id: number; session_id: number | null; agent_id: number | null; patient_id?: number | null;
  /** The agent's trip reason, e.g. "force_limit", "excursion_limit", "e_stop_remote", "watchdog". */
  kind: string; message: string; at: string; acknowledged: boolean;
}
/** The server's safety-event record (GET /safety-events, POST /safety-events/{id}/ack). */
export interface ServerSafetyEvent {
  id: number; agent_id: number | null; session_id: number | null; patient_id: number | null;
  reason: string; t_s: number | null; detail: string; received_ms: number;
  acknowledged: null | { therapist_id: number; acknowledged_ms: number; note: string | null };
}
export interface LiveSafety { type: "safety"; event: SafetyEvent }
/** Agent link state. `state` is the robot's reported mode ("running", "idle", "safe", …). */
export interface AgentStatus {
  agent_id: number; online: boolean; rtt_ms: number | null; loss_percent: number | null; state: string | null;
}
/** Internal agent update; fields left undefined keep their previous value (the server's
 *  `agent_state` carries the state, `agent_presence` the online flag). */
export interface LiveAgent {
  type: "agent"; agent_id: number; online: boolean;
  rtt_ms?: number | null; loss_percent?: number | null; state?: string | null; session_id?: number | null;
}
/** Server `session_state`: only the new state; the app fetches the session. */
export interface LiveSessionState { type: "session_state"; session_id: number; state: string; detail: string | null }
/** Server `hello`: the client's limits. */
export interface LiveHello { type: "hello"; therapist_id: number; queue_capacity: number; max_rate_hz: number }
/** Answer of POST /sessions/{id}/estop. */
export interface EStopRelayed { session_id: number; delivered_to: number[]; offline: number[] }
/** Robot states that mean "safe": the server's `safe_stop` (and the older assumed `safe`). */
export function isSafeState(s: string | null | undefined): boolean {
  return s === "safe_stop" || s === "safe";
}
/** A perturbation onset detected in a running TIL session (s since the session started). */
export interface LiveOnset { type: "onset"; session_id: number; t_s: number }
/** Sent once on connect: the current state so the board needs no extra round trips. */
export interface LiveSnapshot { type: "snapshot"; agents: AgentStatus[]; safety: SafetyEvent[]; running_session_ids?: number[] }

/** One axis of a running TIL estimate (server `clinic::estimates::AxisEstimate`). */
export interface AxisEstimate {
  axis: string; m: number | null; b: number | null; k: number | null;
  ci95: { m: [number | null, number | null]; b: [number | null, number | null]; k: [number | null, number | null] } | null;
  relative_half_width: { m: number | null; b: number | null; k: number | null } | null;
  usable_perturbations: number; onsets: number; reliable: boolean; waiting: string | null;
  /** The latest (≤ 16) onsets, s of data, oldest first (absent from older servers). */
  recent_onsets_s?: number[];
}
/** A running estimate of a TIL session's therapist impedance (live `identification` frame,
 *  GET /sessions/{id}/identification/live). `final`: on the whole recording after the stop. */
export interface LiveEstimate {
  session_id: number; samples: number; data_s: number; final: boolean; enough: boolean;
  half_width: number; axes: AxisEstimate[]; compute_ms: number;
}
export interface LiveIdentification { type: "identification"; estimate: LiveEstimate }
/** GET /sessions/{id}/identification/live. */
export interface LiveIdentificationHistory { session_id: number; half_width: number; interval_ms: number; estimates: LiveEstimate[] }

export type LiveMessage = LiveTelemetry | LiveSessionChange | LiveSafety | LiveAgent | LiveOnset | LiveSnapshot
  | LiveSessionState | LiveHello | LiveIdentification;

export type SignalKind = "position" | "velocity" | "force";
/** Telemetry signal names: `x_m`, `vx_m_s`, `fx_n` (hand force) per axis; `energy_j` for the
 *  absorbed energy if the server computes it (otherwise the dashboard integrates F·v). */
export function signalName(kind: SignalKind, axis: string): string {
  switch (kind) {
    case "position": return `${axis}_m`;
    case "velocity": return `v${axis}_m_s`;
    case "force": return `f${axis}_n`;
  }
}
export const ENERGY_SIGNAL = "energy_j";

// ---------------------------------------------------------------- identification (extended)

/** One row of the window sweep (Fig. 3.6 / 4.8): fits at window T_w. */
export interface SweepRow {
  axis: string; window_ms: number; count: number; n_total: number; vaf_percent: number;
  m: number; b: number; k: number;
}
/** Model versus measured force for one perturbation. */
export interface FitExample {
  axis: string; onset_s: number; t_s: number[]; measured_n: number[]; model_n: number[];
}
/** Extra fields of GET /sessions/{id}/identification (absent on main today). */
export interface IdentificationExtra { sweep?: SweepRow[]; fit_example?: FitExample | null }

/** GET /sessions/{id}/validation?max_points= (TOOL): actual vs model-predicted slave position
 *  per axis (Fig. 3.8 / 4.12), with the prescription replayed. */
export interface Validation {
  session_id: number; dof: number; prescription_id: number | null;
  impedance: { axis: string; m: number; b: number; k: number }[];
  t_s: number[];
  axes: { axis: string; actual_m: number[]; model_m: number[]; error_m: { rms: number; max: number } }[];
}

// ---------------------------------------------------------------- analysis

/** One condition of a verdict (lar_core::stability::ConditionReport). */
export interface ConditionReport { name: string; min_value: number; worst_omega_rad_s: number; holds: boolean }
/** Every condition's value on a frequency grid (≤ 400 points), by condition name. */
export interface ConditionCurve { omega_rad_s: number[]; conditions: Record<string, number[]> }
export interface Verdict {
  stable: boolean; margin: number; worst_omega_rad_s: number; failed_condition: string | null;
  conditions: ConditionReport[]; poles: [string, unknown][];
  /** Per-frequency values of the verdict's conditions (servers from issue 6 on). */
  curve?: ConditionCurve;
}
/** POST /analysis/stability: the `lar stability` report, plus `curve` (assumed): every
 *  condition's value on the frequency grid, for the binding-condition plot. */
export interface StabilityReport {
  llewellyn: Verdict; series_shunt: Verdict; series_shunt_consistent_branch: Verdict | null;
  closed_form: unknown; symmetrization: { holds: boolean; residual: number } | null; warnings: string[];
  closed_loop?: { max_real_part: number; stable: boolean };
  /** Top-level curve of the series-shunt verdict (the contract's first draft; the verdicts'
   *  own `curve` is preferred). */
  curve?: ConditionCurve;
}
/** Body of POST /analysis/stability: the `lar stability` case JSON (see core/src/bin/lar/stability.rs). */
export type StabilityCase = Record<string, unknown>;

/** The reduced desired impedance as `lar desired-impedance` reports it. */
export interface Desired { m: number; b: number; k: number; zeta: number | null; cost: number; meets_zeta_min: boolean }
