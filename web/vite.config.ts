import { defineConfig } from "vitest/config";

// The server serves web/dist at "/" and the API under /api/v1; in `npm run dev` Vite proxies
// the API (REST and the live websocket) to a server on TANDEM_DEV_API (default 127.0.0.1:8080).
const env = (globalThis as { process?: { env: Record<string, string | undefined> } }).process?.env ?? {};
const api = env.TANDEM_DEV_API ?? "http://127.0.0.1:8080";

export default defineConfig({
  base: "/",
  build: { outDir: "dist", sourcemap: true, target: "es2022" },
  server: { proxy: { "/api": { target: api, ws: true, changeOrigin: false } } },
  test: { environment: "node", include: ["test/**/*.test.ts"] },
});
