// A tiny element builder (no framework): h("button", {class: "x", onclick}, "text").

type Attrs = Record<string, string | number | boolean | ((ev: Event) => void) | undefined | null>;
type Child = Node | string | number | null | undefined | false;

export function h<K extends keyof HTMLElementTagNameMap>(tag: K, attrs: Attrs = {}, ...children: (Child | Child[])[]): HTMLElementTagNameMap[K] {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null || v === false) continue;
    if (typeof v === "function") el.addEventListener(k.replace(/^on/, ""), v as EventListener);
    else if (k === "style") el.style.cssText = String(v); // CSSOM, allowed under a strict style-src CSP
    else if (v === true) el.setAttribute(k, "");
    else el.setAttribute(k, String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

export function clear(el: Element): void {
  while (el.firstChild) el.removeChild(el.firstChild);
}

/** A status line for errors and confirmations (aria-live so screen readers announce it). */
export function statusLine(): HTMLParagraphElement & { show(msg: string, kind?: "error" | "ok"): void } {
  const p = h("p", { class: "status", role: "status", "aria-live": "polite" }) as HTMLParagraphElement & { show(msg: string, kind?: "error" | "ok"): void };
  p.show = (msg, kind = "error") => {
    p.textContent = msg;
    p.className = `status ${kind}`;
  };
  return p;
}

export function errorText(e: unknown): string {
  if (e && typeof e === "object" && "describe" in e && typeof (e as { describe: unknown }).describe === "function") {
    return (e as { describe(): string }).describe();
  }
  return String(e);
}
