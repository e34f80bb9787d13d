// What every page shares: the navigation, sign-in, the role's controls, and the e-stop (always in view,
// also on the Escape key, for any signed-in token: every valid token may e-stop).

import { ApiError, get, post, setToken, token } from "./api.js";

const ROLES = ["viewer", "submitter", "operator", "admin"];
const PAGES = [
  ["rig", "/", "Rig"],
  ["jobs", "/jobs.html", "Jobs"],
  ["calibration", "/calibration.html", "Calibration"],
  ["trends", "/trends.html", "Trends"],
];
export const ESTOP_KEY = "Escape";

export function allows(role, needed) {
  return ROLES.indexOf(role) >= ROLES.indexOf(needed) && ROLES.includes(needed);
}

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "text") node.textContent = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child !== null && child !== undefined) node.append(child instanceof Node ? child : String(child));
  }
  return node;
}

export function status(message, kind = "info") {
  const box = document.getElementById("status");
  if (!box) return;
  box.textContent = message;
  box.dataset.kind = kind;
}

export function fmtTime(iso) {
  if (!iso) return "";
  const date = new Date(iso);
  return Number.isNaN(date.getTime()) ? String(iso) : date.toLocaleString(undefined, { hour12: false });
}

export function fmtNumber(value, digits = 4) {
  if (value === null || value === undefined || value === "") return "";
  const number = Number(value);
  if (!Number.isFinite(number)) return String(value);
  return Math.abs(number) >= 1e4 || (Math.abs(number) < 1e-3 && number !== 0)
    ? number.toExponential(digits - 1)
    : number.toPrecision(digits).replace(/\.?0+$/, "");
}

function header(current) {
  const nav = el("nav", { "aria-label": "Pages" },
    el("ul", {}, PAGES.map(([id, href, label]) =>
      el("li", {}, el("a", { href, "aria-current": id === current ? "page" : null, text: label })))));
  const who = el("span", { id: "who", role: "status", "aria-live": "polite" });
  const signOut = el("button", { type: "button", id: "sign-out", hidden: true, text: "Sign out",
    onclick: () => { setToken(null); location.reload(); } });
  const estop = el("button", {
    type: "button", id: "estop", class: "estop", "aria-keyshortcuts": ESTOP_KEY, disabled: true,
    title: `Emergency stop: valve safe at once (key: ${ESTOP_KEY})`, text: `E-STOP (${ESTOP_KEY})`,
    onclick: () => emergencyStop(),
  });
  const estopResult = el("span", { id: "estop-result", role: "status", "aria-live": "assertive" });
  return el("div", { class: "bar" }, el("strong", { class: "brand", text: "HIL rig" }), nav, who, signOut,
    el("div", { class: "estop-box" }, estop, estopResult));
}

// Sent at once, answered by the service after the safe command is on the bus.
export async function emergencyStop() {
  const result = document.getElementById("estop-result");
  const clickedAt = performance.now();
  window.rigLastEstop = { clickedAtMs: Date.now(), answered: false };
  result.textContent = "e-stop sent…";
  try {
    const answer = await post("/api/rig/estop", {});
    const ms = performance.now() - clickedAt;
    window.rigLastEstop = { ...window.rigLastEstop, answered: true, answer };
    result.textContent = `e-stop done (${ms.toFixed(0)} ms)`;
    document.dispatchEvent(new CustomEvent("rig:estop", { detail: answer }));
  } catch (error) {
    window.rigLastEstop = { ...window.rigLastEstop, error: String(error) };
    result.textContent = `e-stop failed: ${error.message}`;
  }
}

function onKey(event) {
  if (event.key !== ESTOP_KEY || !token()) return;
  event.preventDefault();
  emergencyStop();
}

function signInForm(onDone, message) {
  const input = el("input", { id: "token-input", type: "password", name: "token", autocomplete: "off",
    required: true, spellcheck: "false" });
  const error = el("p", { id: "signin-error", role: "alert", text: message || "" });
  const form = el("form", { id: "signin", "aria-labelledby": "signin-title" },
    el("h1", { id: "signin-title", text: "Sign in" }),
    el("p", { text: "Paste the token `rig serve token add` printed. It is kept in this tab only." }),
    el("label", { for: "token-input", text: "Token" }), input,
    el("button", { type: "submit", text: "Sign in" }), error);
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    setToken(input.value.trim());
    try {
      onDone(await whoAmI());
    } catch (failure) {
      setToken(null);
      error.textContent = failure instanceof ApiError && failure.status === 401
        ? "That token is not valid (unknown or revoked)." : `Cannot sign in: ${failure.message}`;
    }
  });
  return form;
}

export async function whoAmI() {
  return get("/api/me");
}

// Show role-gated parts: [data-needs=ROLE] stays hidden (and out of the accessibility tree) below ROLE.
export function applyRole(role, root = document) {
  for (const node of root.querySelectorAll("[data-needs]")) node.hidden = !allows(role, node.dataset.needs);
}

// Page entry: header, then sign-in if needed, then init(session) with {name, role}.
export async function startPage(current, init) {
  document.getElementById("top").append(header(current));
  document.addEventListener("keydown", onKey);
  const main = document.getElementById("main");
  let signedIn = false;
  const run = (session) => {
    signedIn = true;
    document.getElementById("signin")?.remove();
    main.hidden = false;
    document.getElementById("who").textContent = `${session.name} (${session.role})`;
    document.getElementById("sign-out").hidden = false;
    document.getElementById("estop").disabled = false;
    document.body.dataset.role = session.role;
    applyRole(session.role);
    init(session);
  };
  const ask = (message) => {
    signedIn = false;
    main.hidden = true;
    document.getElementById("signin")?.remove();
    main.before(signInForm(run, message));
    document.getElementById("token-input").focus();
  };
  // a token revoked while the page is open: back to the sign-in form (the form itself says why it refused)
  document.addEventListener("rig:unauthorized", () => {
    if (signedIn) { setToken(null); ask("Signed out: the token was refused (revoked?)."); }
  });
  if (!token()) return ask();
  try {
    run(await whoAmI());
  } catch (error) {
    if (!(error instanceof ApiError && error.status === 401)) ask(`Cannot reach the service: ${error.message}`);
  }
}
