// The one place that talks HTTP to the hospital server. Every REST call goes through
// `Http.request`, which sends the session cookie, JSON-encodes bodies and turns the server's
// `{"error":{"code","message","field"}}` bodies into `ApiError`s.

/** Error codes the server documents (docs/api.md), plus `network` for transport failures. */
export type ErrorCode =
  | "malformed" | "unauthenticated" | "bad_credentials" | "not_found" | "conflict"
  | "timeout" | "payload_too_large" | "unsupported_media_type" | "invalid"
  | "too_many_attempts" | "internal" | "network";

export class ApiError extends Error {
  constructor(
    readonly status: number,
    readonly code: ErrorCode | string,
    message: string,
    readonly field: string | null,
  ) {
    super(message);
    this.name = "ApiError";
  }
  /** "field: message" when the server named a field. */
  describe(): string {
    return this.field ? `${this.field}: ${this.message}` : this.message;
  }
}

export type FetchLike = (input: string, init?: RequestInit) => Promise<Response>;

export interface HttpOptions {
  /** Prefix of every path, default "/api/v1". */
  base?: string;
  /** Injected for tests and for non-browser use; defaults to the global fetch. */
  fetch?: FetchLike;
  /** Called on every 401 (except at sign-in) so the app can return to the sign-in view. */
  onUnauthenticated?: () => void;
}

export class Http {
  readonly base: string;
  private readonly fetchFn: FetchLike;
  private readonly onUnauthenticated: () => void;

  constructor(opts: HttpOptions = {}) {
    this.base = opts.base ?? "/api/v1";
    this.fetchFn = opts.fetch ?? ((i, init) => fetch(i, init));
    this.onUnauthenticated = opts.onUnauthenticated ?? (() => {});
  }

  async request<T>(method: string, path: string, body?: unknown, query?: Record<string, string>): Promise<T> {
    let url = this.base + path;
    if (query) {
      const qs = new URLSearchParams(query).toString();
      if (qs) url += "?" + qs;
    }
    const init: RequestInit = {
      method,
      credentials: "same-origin",
      headers: body === undefined ? { Accept: "application/json" }
        : { Accept: "application/json", "Content-Type": "application/json" },
    };
    if (body !== undefined) init.body = JSON.stringify(body);
    let res: Response;
    try {
      res = await this.fetchFn(url, init);
    } catch (e) {
      throw new ApiError(0, "network", `cannot reach the server (${String(e)})`, null);
    }
    if (res.status === 204) return undefined as T;
    const text = await res.text();
    if (!res.ok) {
      const err = parseError(res.status, text);
      if (res.status === 401 && path !== "/auth/login") this.onUnauthenticated();
      throw err;
    }
    if (!text) return undefined as T;
    try {
      return JSON.parse(text) as T;
    } catch {
      throw new ApiError(res.status, "malformed", "the server sent a response that is not JSON", null);
    }
  }
}

/** The server's error body, or a generic error for the status when the body is not one. */
export function parseError(status: number, text: string): ApiError {
  try {
    const v = JSON.parse(text) as { error?: { code?: unknown; message?: unknown; field?: unknown } };
    const e = v.error;
    if (e && typeof e.code === "string" && typeof e.message === "string") {
      return new ApiError(status, e.code, e.message, typeof e.field === "string" ? e.field : null);
    }
  } catch {
    // fall through
  }
  return new ApiError(status, status >= 500 ? "internal" : "malformed", `HTTP ${status}`, null);
}
