import { describe, expect, it } from "vitest";
import { PRESETS, bilateralCase, bilateralForm, bindingCondition } from "../src/model/stabilitycase";

describe("stability workbench model", () => {
  it("round-trips the bilateral presets through the form", () => {
    for (const [name, c] of Object.entries(PRESETS)) {
      const f = bilateralForm(c);
      if ((c.network as { kind: string }).kind !== "bilateral-peb") {
        expect(f, name).toBeNull();
        continue;
      }
      expect(bilateralCase(f!), name).toEqual(c);
    }
  });

  it("drops the value of passive terminations", () => {
    const f = bilateralForm(PRESETS["Bilateral PEB, gain set 1 (ch. 5)"]!)!;
    f.terminations[0] = { kind: "passive", value: 3 };
    expect((bilateralCase(f).terminations as unknown[])[0]).toEqual({ kind: "passive" });
  });

  it("the binding condition is the one with the smallest worst value", () => {
    const c = [{ name: "a", min_value: 0.2 }, { name: "b", min_value: -0.1 }, { name: "c", min_value: 0 }];
    expect(bindingCondition(c)?.name).toBe("b");
    expect(bindingCondition([])).toBeNull();
  });
});
