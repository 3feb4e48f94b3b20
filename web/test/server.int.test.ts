// The API client against a real `server serve` (runs only when TANDEM_TEST_SERVER is set, e.g.
// TANDEM_TEST_SERVER=http://127.0.0.1:18087 TANDEM_TEST_EMAIL=… TANDEM_TEST_PASSWORD=… npm test).
// Node's fetch keeps no cookies, so a small jar carries the session cookie like a browser would.
import { describe, expect, it } from "vitest";
import { Api, ApiError, type FetchLike } from "../src/api";

const env = (globalThis as { process?: { env: Record<string, string | undefined> } }).process?.env ?? {};
const base = env.TANDEM_TEST_SERVER;

function cookieFetch(): FetchLike {
  let cookie = "";
  return async (url, init) => {
    const headers = new Headers(init?.headers);
    if (cookie) headers.set("Cookie", cookie);
    const res = await fetch(url, { ...init, headers });
    const set = res.headers.get("set-cookie");
    if (set) cookie = set.split(";")[0] ?? "";
    return res;
  };
}

describe.skipIf(!base)("against a running server", () => {
  it("signs in, records patients, sessions and prescriptions, and maps errors", async () => {
    const api = new Api({ base: `${base}/api/v1`, fetch: cookieFetch() });
    await expect(api.patients()).rejects.toMatchObject({ status: 401, code: "unauthenticated" });
    const me = await api.login(env.TANDEM_TEST_EMAIL ?? "", env.TANDEM_TEST_PASSWORD ?? "");
    expect(me.email).toBe(env.TANDEM_TEST_EMAIL);

    const bad = await api.createPatient({ name: "X", date_of_birth: "1850-01-01", notes: "" }).catch((e: unknown) => e);
    expect(bad).toBeInstanceOf(ApiError);
    expect((bad as ApiError).status).toBe(422);
    expect((bad as ApiError).field).toBe("date_of_birth");

    const p = await api.createPatient({ name: `Int ${Date.now()}`, date_of_birth: "1970-05-06", notes: "integration" });
    expect((await api.patients()).some((x) => x.id === p.id)).toBe(true);
    const { agent } = await api.createAgent(`home-${p.id}`, "home", p.id);
    const tasks = await api.tasks();
    const screw = tasks.find((t) => t.code === "screwdriving");
    expect(screw?.axes).toEqual(["y"]);

    const start = new Date(Date.now() + 3_600_000);
    const s = await api.createSession({
      patient_id: p.id, task: "screwdriving", kind: "TOOL", home_agent_id: agent.id,
      scheduled_start: start.toISOString(), scheduled_end: new Date(start.getTime() + 1_800_000).toISOString(),
    });
    expect(s.state).toBe("scheduled");
    const sched = await api.schedule(new Date(start.getTime() - 60_000), new Date(start.getTime() + 60_000));
    expect(sched.some((e) => e.session_id === s.id && e.patient_name === p.name)).toBe(true);
    // TOOL without an approved prescription cannot start
    await expect(api.startSession(s.id)).rejects.toMatchObject({ status: 409, code: "conflict" });

    const rx = await api.createPrescription(p.id, { task: "screwdriving", axes: [{ axis: "y", m: 1.92, b: 80, k: 1454.52 }] });
    expect([rx.status, rx.version, rx.passive]).toEqual(["proposed", 1, true]);
    expect(rx.zeta_min).toBeCloseTo(80 / (2 * Math.sqrt(1.92 * 1454.52)), 6);
    const approved = await api.approvePrescription(rx.id);
    expect(approved.status).toBe("approved");
    await api.logout();
    await expect(api.patients()).rejects.toMatchObject({ status: 401 });
  });
});
