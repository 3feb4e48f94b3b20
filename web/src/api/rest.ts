// Typed REST calls, one method per route (docs/api.md). Routes marked "assumed" are not on
// main yet; see pending.ts.

import { Http, type HttpOptions } from "./http";
import type { EStopRelayed, LiveIdentificationHistory } from "./pending";
import { safetyEventFromServer } from "./live";
import type {
  Agent, AgentRole, AxisIdentification, NewPatient, NewPrescription, NewSession, Note, Patient, Plan, PlanIn, Progress,
  Prescription, Preview, PreviewRequest, RationalJson, ScheduleEntry, Session, SessionEvent, StopRequest, Task, Therapist,
} from "./types";
import type {
  Desired, IdentificationExtra, SafetyEvent, StabilityCase, StabilityReport, Validation,
} from "./pending";


export interface Identification extends IdentificationExtra { session_id: number; axes: AxisIdentification[] }

export class Api {
  readonly http: Http;
  constructor(opts: HttpOptions = {}) {
    this.http = new Http(opts);
  }

  // auth
  login(email: string, password: string): Promise<Therapist> {
    return this.http.request("POST", "/auth/login", { email, password });
  }
  logout(): Promise<void> {
    return this.http.request("POST", "/auth/logout");
  }

  // patients, agents, tasks
  patients(): Promise<Patient[]> { return this.http.request("GET", "/patients"); }
  patient(id: number): Promise<Patient> { return this.http.request("GET", `/patients/${id}`); }
  plan(id: number): Promise<Plan> { return this.http.request("GET", `/patients/${id}/plan`); }
  putPlan(id: number, plan: PlanIn): Promise<Plan> { return this.http.request("PUT", `/patients/${id}/plan`, plan); }
  progress(id: number): Promise<Progress> { return this.http.request("GET", `/patients/${id}/progress`); }
  progressCsvUrl(id: number): string { return `${this.http.base}/patients/${id}/progress?format=csv`; }
  /** The patient's timeline: notes on the patient and on its sessions, oldest first. */
  patientNotes(id: number): Promise<Note[]> { return this.http.request("GET", `/patients/${id}/notes`); }
  addPatientNote(id: number, text: string): Promise<Note> { return this.http.request("POST", `/patients/${id}/notes`, { text }); }
  addSessionNote(id: number, text: string): Promise<Note> { return this.http.request("POST", `/sessions/${id}/notes`, { text }); }
  createPatient(p: NewPatient): Promise<Patient> { return this.http.request("POST", "/patients", p); }
  agents(): Promise<Agent[]> { return this.http.request("GET", "/agents"); }
  createAgent(name: string, role: AgentRole, patient_id?: number): Promise<{ agent: Agent; token: string }> {
    return this.http.request("POST", "/agents", { name, role, ...(patient_id === undefined ? {} : { patient_id }) });
  }
  tasks(): Promise<Task[]> { return this.http.request("GET", "/tasks"); }

  // sessions and schedule
  sessions(): Promise<Session[]> { return this.http.request("GET", "/sessions"); }
  session(id: number): Promise<Session> { return this.http.request("GET", `/sessions/${id}`); }
  createSession(s: NewSession): Promise<Session> { return this.http.request("POST", "/sessions", s); }
  startSession(id: number): Promise<Session> { return this.http.request("POST", `/sessions/${id}/start`); }
  cancelSession(id: number, reason: string): Promise<Session> { return this.http.request("POST", `/sessions/${id}/cancel`, { reason }); }
  rescheduleSession(id: number, scheduled_start: string, scheduled_end: string): Promise<Session> {
    return this.http.request("PATCH", `/sessions/${id}`, { scheduled_start, scheduled_end });
  }
  sessionEvents(id: number): Promise<SessionEvent[]> { return this.http.request("GET", `/sessions/${id}/events`); }
  liveIdentification(id: number): Promise<LiveIdentificationHistory> {
    return this.http.request("GET", `/sessions/${id}/identification/live`);
  }
  stopSession(id: number, req: StopRequest): Promise<Session> {
    return this.http.request("POST", `/sessions/${id}/stop`, req);
  }
  schedule(from: Date, to: Date): Promise<ScheduleEntry[]> {
    return this.http.request("GET", "/schedule", undefined, { from: from.toISOString(), to: to.toISOString() });
  }
  identification(sessionId: number): Promise<Identification> {
    return this.http.request("GET", `/sessions/${sessionId}/identification`);
  }
  recordingCsvUrl(sessionId: number): string {
    return `${this.http.base}/sessions/${sessionId}/recording?format=csv`;
  }

  // prescriptions
  prescriptions(patientId: number): Promise<Prescription[]> {
    return this.http.request("GET", `/patients/${patientId}/prescriptions`);
  }
  createPrescription(patientId: number, p: NewPrescription): Promise<Prescription> {
    return this.http.request("POST", `/patients/${patientId}/prescriptions`, p);
  }
  /** Approve; `overrideReason` is required (409 `preview_trips`) when the preview trips. */
  approvePrescription(id: number, overrideReason?: string): Promise<Prescription> {
    return this.http.request("POST", `/prescriptions/${id}/approve`, overrideReason ? { override_reason: overrideReason } : undefined);
  }
  /** The counterfactual preview: replayed on the patient's recorded hand force (409
   *  `no_recording` when there is none). */
  previewPrescription(id: number, req: PreviewRequest = {}): Promise<Preview> {
    return this.http.request("POST", `/prescriptions/${id}/preview`, req);
  }

  // assumed (not on main yet)
  /** E-stop: relayed to the session's online agents (`{session_id, delivered_to, offline}`); the
   *  safe state then arrives live as `agent_state` `safe_stop`. */
  estop(sessionId: number, reason = "e-stop from the dashboard"): Promise<EStopRelayed> {
    return this.http.request("POST", `/sessions/${sessionId}/estop`, { reason });
  }
  /** Release the e-stop latched on the session's agents (they reset their supervisor). */
  resetEstop(sessionId: number): Promise<EStopRelayed> {
    return this.http.request("POST", `/sessions/${sessionId}/reset-estop`);
  }
  /** Safety events of the caller's patients, newest first (normalised; see
   *  `safetyEventFromServer`). */
  async safetyEvents(q: { unacknowledged?: boolean; session_id?: number; patient_id?: number; limit?: number } = {}): Promise<SafetyEvent[]> {
    const query: Record<string, string> = {};
    if (q.unacknowledged) query.unacknowledged = "true";
    if (q.session_id !== undefined) query.session_id = String(q.session_id);
    if (q.patient_id !== undefined) query.patient_id = String(q.patient_id);
    if (q.limit !== undefined) query.limit = String(q.limit);
    const raw = await this.http.request<unknown[]>("GET", "/safety-events", undefined, query);
    return (Array.isArray(raw) ? raw : []).map(safetyEventFromServer).filter((e): e is SafetyEvent => e !== null);
  }
  /** Acknowledge one safety event: 200 with the event; 409 when it already was acknowledged. */
  async acknowledge(eventId: number, note?: string): Promise<SafetyEvent | null> {
    return safetyEventFromServer(await this.http.request<unknown>("POST", `/safety-events/${eventId}/ack`, note ? { note } : {}));
  }
  /** TOOL validation: actual vs model-predicted slave position, decimated to `maxPoints`. */
  validation(sessionId: number, maxPoints = 2000): Promise<Validation> {
    return this.http.request("GET", `/sessions/${sessionId}/validation`, undefined, { max_points: String(maxPoints) });
  }
  stability(c: StabilityCase): Promise<StabilityReport> {
    return this.http.request("POST", "/analysis/stability", c);
  }
  desiredImpedance(c: Record<string, unknown>): Promise<{ dof: number; zd?: RationalJson; desired?: Desired }> {
    return this.http.request("POST", "/analysis/desired-impedance", c);
  }
}
