// The REST client against a scripted transport (an injected fetch returning real Response
// objects): what is sent, and how the server's documented answers are turned into values/errors.
import { describe, expect, it } from "vitest";
import { Api, ApiError, type FetchLike } from "../src/api";

interface Call { url: string; init: RequestInit }
function transport(answers: Response[]): { fetch: FetchLike; calls: Call[] } {
  const calls: Call[] = [];
  return {
    calls,
    fetch: async (url, init) => {
      calls.push({ url, init: init ?? {} });
      const r = answers.shift();
      if (!r) throw new TypeError("Failed to fetch");
      return r;
    },
  };
}
const json = (status: number, body: unknown) => new Response(JSON.stringify(body), { status, headers: { "Content-Type": "application/json" } });

describe("Api", () => {
  it("signs in with a JSON body and same-origin credentials", async () => {
    const t = transport([json(200, { id: 1, email: "t@x", name: "T" })]);
    const api = new Api({ fetch: t.fetch });
    expect(await api.login("t@x", "pw")).toEqual({ id: 1, email: "t@x", name: "T" });
    const c = t.calls[0]!;
    expect(c.url).toBe("/api/v1/auth/login");
    expect(c.init.method).toBe("POST");
    expect(c.init.credentials).toBe("same-origin");
    expect((c.init.headers as Record<string, string>)["Content-Type"]).toBe("application/json");
    expect(JSON.parse(c.init.body as string)).toEqual({ email: "t@x", password: "pw" });
  });

  it("sends GETs without a body or content type and encodes the schedule window", async () => {
    const t = transport([json(200, [])]);
    const api = new Api({ fetch: t.fetch });
    await api.schedule(new Date("2026-12-14T00:00:00Z"), new Date("2026-12-21T00:00:00Z"));
    const c = t.calls[0]!;
    expect(c.url).toBe("/api/v1/schedule?from=2026-12-14T00%3A00%3A00.000Z&to=2026-12-21T00%3A00%3A00.000Z");
    expect(c.init.body).toBeUndefined();
    expect((c.init.headers as Record<string, string>)["Content-Type"]).toBeUndefined();
  });

  it("turns the error body into an ApiError naming the field", async () => {
    const t = transport([json(422, { error: { code: "invalid", message: "must be YYYY-MM-DD", field: "date_of_birth" } })]);
    const api = new Api({ fetch: t.fetch });
    const err = await api.createPatient({ name: "A", date_of_birth: "x", notes: "" }).catch((e: unknown) => e);
    expect(err).toBeInstanceOf(ApiError);
    const e = err as ApiError;
    expect([e.status, e.code, e.field]).toEqual([422, "invalid", "date_of_birth"]);
    expect(e.describe()).toBe("date_of_birth: must be YYYY-MM-DD");
  });

  it("reports 401 to the app, except for a failed sign-in", async () => {
    let signedOut = 0;
    const t = transport([
      json(401, { error: { code: "unauthenticated", message: "authentication required", field: null } }),
      json(401, { error: { code: "bad_credentials", message: "wrong email or password", field: null } }),
    ]);
    const api = new Api({ fetch: t.fetch, onUnauthenticated: () => signedOut++ });
    await expect(api.patients()).rejects.toMatchObject({ status: 401, code: "unauthenticated" });
    await expect(api.login("a", "b")).rejects.toMatchObject({ status: 401, code: "bad_credentials" });
    expect(signedOut).toBe(1);
  });

  it("maps 204, non-JSON error bodies and transport failures", async () => {
    const t = transport([new Response(null, { status: 204 }), new Response("<html>bad gateway</html>", { status: 502 })]);
    const api = new Api({ fetch: t.fetch });
    expect(await api.logout()).toBeUndefined();
    await expect(api.agents()).rejects.toMatchObject({ status: 502, code: "internal" });
    await expect(api.tasks()).rejects.toMatchObject({ status: 0, code: "network" });
  });

  it("routes session actions and the stop outcome", async () => {
    const t = transport([json(200, {}), json(200, {}), json(200, {})]);
    const api = new Api({ fetch: t.fetch });
    await api.startSession(7);
    await api.stopSession(7, { outcome: "aborted", reason: "patient tired" });
    await api.approvePrescription(3);
    expect(t.calls.map((c) => `${c.init.method} ${c.url}`)).toEqual([
      "POST /api/v1/sessions/7/start", "POST /api/v1/sessions/7/stop", "POST /api/v1/prescriptions/3/approve",
    ]);
    expect(JSON.parse(t.calls[1]!.init.body as string)).toEqual({ outcome: "aborted", reason: "patient tired" });
  });
});
