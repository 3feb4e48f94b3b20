// TOOL validation plot (actual vs model-predicted slave position per axis), shared by the
// prescription page and the session page. Fixed plot sizes; a 404 (no trace yet, or a server
// without the route) is said in words, not shown as an error.

import type { Ctx } from "../app";
import { ApiError } from "../api";
import { toSig } from "../model/format";
import { validationAxes } from "../model/validation";
import { clear, errorText, h } from "../ui/dom";
import { makePlot } from "../ui/plot";

const VW = 760;
const VH = 230;

export async function renderValidationOf(ctx: Ctx, root: HTMLElement, sessionId: number): Promise<boolean> {
  clear(root);
  try {
    const v = await ctx.api.validation(sessionId, 2000);
    const axes = validationAxes(v);
    root.append(h("p", { class: "meta" }, `Session ${v.session_id}` + (v.prescription_id !== null ? ` · prescription ${v.prescription_id}` : "") +
      ` · ${v.t_s.length} points`));
    for (const a of axes) {
      const box = h("figure", { class: "plot-box validation", style: `width:${VW}px;height:${VH + 60}px`, "aria-label": `TOOL validation, axis ${a.axis}` });
      root.append(h("h3", {}, `Axis ${a.axis}: tracking error rms ${toSig(a.rms_mm, 3)} mm, max ${toSig(a.max_mm, 3)} mm` +
        (a.impedance ? ` (M ${toSig(a.impedance.m, 3)} kg, B ${toSig(a.impedance.b, 3)} N·s/m, K ${toSig(a.impedance.k, 3)} N/m)` : "")), box);
      makePlot(box, {
        width: VW, height: VH, xLabel: "t (s)", yLabel: "mm",
        series: [{ label: `actual ${a.axis}`, unit: "mm" }, { label: `model-predicted ${a.axis}`, unit: "mm", dash: [6, 3] }],
      }, [a.t_s, a.actual_mm, a.model_mm]);
    }
    return true;
  } catch (e) {
    root.append(h("p", { class: "meta" }, e instanceof ApiError && e.status === 404
      ? `No validation trace for session ${sessionId} (this server has no validation route).`
      : e instanceof ApiError && e.status === 409
        ? `No validation trace for session ${sessionId} yet: ${e.message}`
        : errorText(e)));
    return false;
  }
}
