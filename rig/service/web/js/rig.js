// The rig page: state, lease, the current job's live charts and events, the start form, the queue.

import { del, get, post, query } from "./api.js";
import { LiveCharts } from "./chart.js";
import { jobLink, jobWhat } from "./jobs-common.js";
import { allows, el, fmtTime, startPage, status } from "./layout.js";
import { followJob } from "./live.js";

const POLL_MS = 1000;
// Which kinds a role may submit (the API decides anyway: this only keeps the form honest).
const KINDS = [
  ["run", "run (moves the rig)", "operator"],
  ["test", "test plan", "submitter"],
  ["commission", "commission", "submitter"],
  ["simulate", "simulate", "submitter"],
];

let session = null;
let charts = null;
let following = null; // {id, stop}
// The last job followed: its stream ends with the job, and a poll that still names it (the service not yet
// done with it) must not follow it again, which would clear a chart that is complete.
let followedId = null;
let rig = {};

// The rig's job, else the one running beside it (a simulation, a commissioning step on the model).
function currentJobId(state) {
  return state.job ?? state.side_job ?? null;
}

function renderState(state) {
  rig = state;
  const badge = document.getElementById("rig-state");
  badge.textContent = state.state;
  badge.dataset.state = state.state;
  document.getElementById("rig-reason").textContent = state.fault || (state.health && !state.health.ok ? state.health.line : "") || "";
  const lease = state.lease;
  const holder = lease && (lease.holder || lease.name || lease.token_name);
  document.getElementById("rig-lease").textContent = holder
    ? `leased by ${holder}${lease.expires_at ? ` until ${fmtTime(lease.expires_at)}` : ""}` : "not leased";
  const mine = holder && session && holder === session.name;
  document.getElementById("clear-fault").disabled = state.state !== "fault";
  document.getElementById("lease-hold").disabled = Boolean(holder);
  document.getElementById("lease-renew").disabled = !mine;
  document.getElementById("lease-release").disabled = !mine;
  const jobId = currentJobId(state);
  document.getElementById("cancel-job").disabled = jobId == null;
  if (jobId != null && jobId !== followedId) follow(jobId);
  if (jobId == null && !following) document.getElementById("current-job").textContent = "none";
}

function addEvent(event) {
  const list = document.getElementById("live-events");
  const level = event.level || "info";
  const text = event.message ?? event.text ?? JSON.stringify(event);
  list.append(el("li", { "data-level": level },
    `${event.t_s !== undefined ? `t = ${Number(event.t_s).toFixed(3)} s ` : ""}${event.kind || level}: ${text}`));
  while (list.children.length > 50) list.firstChild.remove();
}

function showQuestion(payload) {
  const box = document.getElementById("question");
  const text = payload && (payload.question || payload.prompt);
  box.hidden = !text;
  if (text) document.getElementById("question-text").textContent = text;
}

async function follow(jobId) {
  followedId = jobId;
  following?.stop();
  charts.clear();
  document.getElementById("live-events").replaceChildren();
  const current = document.getElementById("current-job");
  current.replaceChildren(el("a", { href: `/job.html?id=${encodeURIComponent(jobId)}`, text: `job ${jobId}` }));
  try {
    const job = await get(`/api/jobs/${encodeURIComponent(jobId)}`);
    current.replaceChildren(jobLink(job), ` ${jobWhat(job)} — ${job.state}`);
    showQuestion(job);
  } catch (error) {
    status(`job ${jobId}: ${error.message}`, "error");
  }
  const stop = followJob(jobId, {
    onState: (payload) => {
      const state = payload && typeof payload === "object" ? payload.state : payload;
      current.dataset.state = state;
      const link = current.querySelector("a");
      current.replaceChildren(link || `job ${jobId}`, ` — ${state}`);
      showQuestion(payload);
    },
    onEvent: addEvent,
    onCycles: (batch) => charts.push(batch),
    onClose: () => { if (following && following.id === jobId) following = null; },
  });
  following = { id: jobId, stop };
}

let polling = false;   // one poll at a time: a slow answer makes the next tick wait, not pile up

async function poll() {
  if (polling) return;
  polling = true;
  try {
    await pollOnce();
  } finally {
    polling = false;
  }
}

async function pollOnce() {
  try {
    renderState(await get("/api/rig"));
  } catch (error) {
    status(`rig state: ${error.message}`, "error");
  }
  try {
    const page = await get(`/api/jobs${query({ state: "queued", limit: 50 })}`);
    const rows = (page.jobs || page.items || []).map((job) => el("tr", {},
      el("td", {}, jobLink(job)), el("td", { text: job.kind }), el("td", { text: jobWhat(job) }),
      el("td", { text: job.priority ?? 0 }), el("td", { text: job.owner || "" }),
      el("td", { text: fmtTime(job.submitted_at) })));
    document.querySelector("#queue tbody").replaceChildren(...rows);
  } catch (error) {
    status(`queue: ${error.message}`, "error");
  }
}

async function act(label, call) {
  try {
    await call();
    status(`${label}: done`);
    await poll();
  } catch (error) {
    status(`${label}: ${error.message}`, "error");
  }
}

function fillSelect(select, values) {
  select.replaceChildren(...values.map((v) => (Array.isArray(v) ? el("option", { value: v[0], text: v[1] })
    : el("option", { value: v, text: v }))));
}

function showKindFields() {
  const kind = document.getElementById("start-kind").value;
  for (const span of document.querySelectorAll("#start-form [data-for]")) {
    const on = span.dataset.for.split(" ").includes(kind);
    span.hidden = !on;
    for (const input of span.querySelectorAll("select, input")) {
      input.disabled = !on || (input.id === "start-sim" && !allows(session.role, "operator"));
    }
  }
}

export function overrideLines(text) {
  const lines = text.split("\n").map((l) => l.trim()).filter(Boolean);
  for (const line of lines) if (line.indexOf("=") < 1) throw new Error(`override "${line}" is not KEY=VALUE`);
  return lines;
}

// The form as the API's JobRequest: {kind, priority, set, ...the kind's own fields}.
export function startBody(form) {
  const data = new FormData(form);
  const kind = data.get("kind");
  const body = { kind, priority: Number(data.get("priority") || 0), set: overrideLines(String(data.get("set") || "")) };
  if (kind === "run") {
    if (data.get("duration_s")) body.duration_s = Number(data.get("duration_s"));
    if (data.get("no_approach")) body.no_approach = true;
  } else if (kind === "test") {
    body.plan = data.get("plan");
    body.target = data.get("target");
  } else if (kind === "commission") {
    body.step = data.get("step");
    body.sim = Boolean(data.get("sim")) || !allows(session.role, "operator");
  }
  return body;
}

async function setUpForm() {
  const kinds = KINDS.filter(([, , needs]) => allows(session.role, needs));
  fillSelect(document.getElementById("start-kind"), kinds.map(([k, label]) => [k, label]));
  let choices = {};
  try {
    choices = await get("/api/choices");
  } catch (error) {
    status(`the service's plans and steps: ${error.message}`, "error");
  }
  document.getElementById("start-config").textContent = choices.config || rig.config || "the service's rig";
  fillSelect(document.getElementById("start-plan"), choices.plans || []);
  const operator = allows(session.role, "operator");
  fillSelect(document.getElementById("start-target"), operator ? ["emulator", "sim", "rig"] : ["emulator", "sim"]);
  fillSelect(document.getElementById("start-step"), [...(choices.steps || []), "all"]);
  const sim = document.getElementById("start-sim");
  if (!operator) { sim.checked = true; sim.disabled = true; }
  document.getElementById("start-kind").addEventListener("change", showKindFields);
  showKindFields();
  document.getElementById("start-submit").disabled = false;   // set up: the form may be sent now
}

// Attached before anything is awaited: a click meanwhile must never submit the form natively.
function wireForm() {
  const form = document.getElementById("start-form");
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const result = document.getElementById("start-result");
    try {
      const job = await post("/api/jobs", startBody(form));
      result.replaceChildren("queued ", jobLink(job));
      result.dataset.jobId = job.id;
      await poll();
    } catch (error) {
      result.textContent = `refused: ${error.message}`;
    }
  });
}

function wire() {
  document.getElementById("clear-fault").addEventListener("click", () => act("clear fault", () => post("/api/rig/clear")));
  document.getElementById("lease-hold").addEventListener("click", () => act("lease", () =>
    post("/api/rig/lease", { ttl_s: Number(document.getElementById("lease-ttl").value) })));
  document.getElementById("lease-renew").addEventListener("click", () => act("renew", () =>
    post("/api/rig/lease/renew", { ttl_s: Number(document.getElementById("lease-ttl").value) })));
  document.getElementById("lease-release").addEventListener("click", () => act("release", () => del("/api/rig/lease")));
  const cancel = () => act("cancel", () => post(`/api/jobs/${encodeURIComponent(currentJobId(rig))}/cancel`));
  document.getElementById("cancel-job").addEventListener("click", cancel);
  document.getElementById("question-cancel").addEventListener("click", cancel);
  document.getElementById("confirm").addEventListener("click", () =>
    act("confirm", () => post(`/api/jobs/${encodeURIComponent(currentJobId(rig))}/confirm`, { answer: "yes" })));
  document.addEventListener("rig:estop", () => poll());
}

startPage("rig", async (who) => {
  session = who;
  charts = new LiveCharts(document.getElementById("live-chart"));
  wireForm();
  wire();
  setInterval(poll, POLL_MS);   // first, so that a first answer slow to come never stops the page's polling
  await poll();
  if (allows(who.role, "submitter")) await setUpForm();
});
