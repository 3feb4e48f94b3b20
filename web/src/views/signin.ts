import { signedInHook, type View } from "../app";
import { errorText, h, statusLine } from "../ui/dom";

export const signinView: View = (ctx, root) => {
  const email = h("input", { id: "email", type: "email", name: "email", autocomplete: "username", required: true });
  const password = h("input", { id: "password", type: "password", name: "password", autocomplete: "current-password", required: true });
  const status = statusLine();
  const submit = h("button", { type: "submit" }, "Sign in");
  const form = h("form", { class: "card signin", "aria-labelledby": "signin-title" },
    h("h1", { id: "signin-title" }, "Tandem — sign in"),
    h("label", { for: "email" }, "Email"), email,
    h("label", { for: "password" }, "Password"), password,
    submit, status);
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    submit.disabled = true;
    try {
      const me = await ctx.api.login(email.value.trim(), password.value);
      password.value = "";
      await signedInHook(ctx)(me);
      ctx.navigate("#/board");
    } catch (e) {
      status.show(errorText(e));
    } finally {
      submit.disabled = false;
    }
  });
  root.append(form);
  email.focus();
};
