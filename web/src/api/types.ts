// Shapes of the REST API on main (server/src/http/*.rs, docs/api.md). Field names match the
// JSON exactly. Timestamps are RFC 3339 strings.

export interface Therapist { id: number; email: string; name: string }

export interface Patient {
  id: number; therapist_id: number; name: string; date_of_birth: string; notes: string; created_at: string;
}
export interface NewPatient { name: string; date_of_birth: string; notes: string }

export type AgentRole = "home" | "master";
export interface Agent {
  id: number; name: string; role: AgentRole; patient_id: number | null;
  created_at: string; last_seen_at: string | null;
}

export interface Task {
  id: number; code: string; name: string; dof: number; axes: string[];
  zero_master_joint_rad: number[]; zero_slave_joint_rad: number[];
  max_joint_speed_rad_s: number; max_joint_accel_rad_s2: number;
  max_hand_force_n: number; max_excursion_m: number;
}

export type SessionKind = "TIL" | "TOOL";
export type SessionState = "scheduled" | "running" | "completed" | "aborted" | "missed" | "cancelled";
export interface Session {
  id: number; therapist_id: number; patient_id: number; task: string; kind: SessionKind;
  state: SessionState; scheduled_start: string; scheduled_end: string;
  home_agent_id: number | null; master_agent_id: number | null; prescription_id: number | null;
  started_at: string | null; ended_at: string | null; abort_reason: string | null;
  cancel_reason: string | null; auto_start: boolean;
}
export interface NewSession {
  patient_id: number; task: string; kind: SessionKind; scheduled_start: string; scheduled_end: string;
  home_agent_id?: number; master_agent_id?: number;
  /** TOOL only: the server's scheduler starts it at its time and completes it at its end. */
  auto_start?: boolean;
}
export interface PlanSlot { weekday: number; time: string }
export interface PlanIn { task: string; minutes_per_session: number; slots: PlanSlot[]; valid_from: string; valid_until: string }
export interface Plan extends PlanIn {
  patient_id: number; sessions_per_week: number; updated_at: string;
  this_week: { week_start: string; prescribed: number; done: number };
  cancelled_sessions: number[] | null; created_sessions: number[] | null;
}
export interface Ci { lo: number; hi: number }
export interface Progress {
  patient_id: number;
  til: { session_id: number; started_at: string; axes: { axis: string; m: number; b: number; k: number; m_ci: Ci | null; b_ci: Ci | null; k_ci: Ci | null }[] }[];
  tool: { session_id: number; started_at: string; state: SessionState; minutes: number; pushes: number | null;
    tracking_rms_m: number | null; tracking_max_m: number | null; peak_force_n: number | null; safety_events: number }[];
  weeks: { week_start: string; prescribed: number; done: number; adherence: number | null }[];
}
/** A therapist's note on a patient or one of its sessions (append-only). */
export interface Note {
  id: number; patient_id: number; session_id: number | null; author_id: number; author: string; text: string; created_at: string;
}
/** One step of a session's timeline (`GET /sessions/{id}/events`). */
export interface SessionEvent {
  at: string; event: string; actor: "therapist" | "scheduler" | "agent"; actor_id: number | null; detail: string | null;
}
export interface StopRequest { outcome: "completed" | "aborted"; reason?: string }

export interface ScheduleEntry {
  session_id: number; patient_id: number; patient_name: string; task: string; kind: SessionKind;
  state: SessionState; scheduled_start: string; scheduled_end: string;
  home_agent_id: number | null; master_agent_id: number | null;
}

export interface Interval { lo: number; hi: number }
export interface AxisIdentification {
  axis: string; method: string; m: number; b: number; k: number;
  m_ci: Interval | null; b_ci: Interval | null; k_ci: Interval | null; ci_level: number | null;
  window_start_s: number; window_end_s: number; vaf_percent: number; created_at: string;
  /** Not yet on main: Table 3.1's "positive fraction" (n_positive / n_total) and window T_w. */
  n_positive?: number; n_total?: number; window_ms?: number;
}

export interface AxisImpedance { axis: string; m: number; b: number; k: number }
/** Z_d as `lar desired-impedance` reports it: descending coefficients in s. */
export interface RationalJson { num: number[]; den: number[] }
export type PrescriptionStatus = "proposed" | "approved" | "superseded";
export interface Prescription {
  id: number; patient_id: number; task: string; version: number; status: PrescriptionStatus;
  axes: AxisImpedance[];
  /** Verbatim from the filer; the dashboard reads `zd` / `{x,y}.zd` / `num,den` (see bode.ts). */
  z_d: unknown;
  source_session_id: number | null; passive: boolean; zeta_min: number;
  created_by: number; created_at: string; approved_by: number | null; approved_at: string | null;
  dispatched_to: number | null; dispatched_at: string | null; superseded_by: number | null;
}
export interface NewPrescription {
  task: string; axes: AxisImpedance[]; z_d?: unknown; source_session_id?: number;
}

/** `POST /prescriptions/{id}/preview` (docs/api.md): the prescription replayed on the simulated
 *  home robot under the patient's recorded hand force. */
export type PreviewSourceKind = "til" | "last_tool";
export interface PreviewRequest { source?: PreviewSourceKind; compare_with?: number; max_points?: number }
export interface PreviewPeak { value: number; limit: number; share: number; index: number; time_s: number }
export interface PreviewTrip { reason: string; time_s: number; index: number | null; value: number | null; limit: number | null; detail: string }
export interface PreviewAxisTrace { axis: string; position_m: number[]; reference_m: number[]; force_n: number[] }
export interface PreviewReport {
  n_dof: number; duration_s: number; cycles: number; truncated: boolean;
  trace: { stride: number; t_s: number[]; axes: PreviewAxisTrace[] };
  peaks: { displacement_m: PreviewPeak; velocity_rad_s: PreviewPeak; accel_rad_s2: PreviewPeak; hand_force_n: PreviewPeak };
  tracking_error_m: { rms: number; max: number };
  shaping_share: number;
  trip: PreviewTrip | null;
}
export interface PreviewCandidate {
  prescription_id: number; version: number; status: PrescriptionStatus; axes: AxisImpedance[]; zeta_min: number; report: PreviewReport;
}
export interface Preview {
  prescription_id: number;
  source: { kind: PreviewSourceKind; session_id: number; channels: string[]; sample_rate_hz: number; samples: number; duration_s: number };
  candidates: PreviewCandidate[];
  trips: boolean;
  compute_ms: number;
}
