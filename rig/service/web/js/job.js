// One job: its figures, its plan's cases, trip and events, artifacts (fetched with the bearer header),
// its report (the same figures as `rig test/commission --report`), config, the commissioning question,
// and "review" of each recording in Rerun's web viewer.

import { fetchBlob, get, post } from "./api.js";
import { LiveCharts } from "./chart.js";
import { figures, jobWhat, verdictOf } from "./jobs-common.js";
import { el, fmtNumber, fmtTime, startPage, status } from "./layout.js";
import { followJob, jobEnded } from "./live.js";

const jobId = new URLSearchParams(location.search).get("id");
let charts = null;
let stopLive = null;
let reportShown = null;   // the SHA-256 of the report on screen: a commissioning rewrites it step by step
let plots = null;
let plotted = null;
const liveEvents = [];

function artifactPath(name) {
  return `/api/jobs/${encodeURIComponent(jobId)}/artifacts/${name.split("/").map(encodeURIComponent).join("/")}`;
}

function fact(list, term, value) {
  if (value === undefined || value === null || value === "") return;
  list.append(el("dt", { text: term }), el("dd", { text: value }));
}

function mm(value) {
  return typeof value === "number" ? fmtNumber(value * 1e3, 3) : "";
}

async function download(name) {
  try {
    const url = URL.createObjectURL(await fetchBlob(artifactPath(name)));
    const a = el("a", { href: url, download: name.split("/").pop() });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  } catch (error) {
    status(`${name}: ${error.message}`, "error");
  }
}

// The report's HTML with its images fetched as artifacts too (they need the header as well).
async function showReport(name, names, sha256) {
  reportShown = sha256;
  try {
    const html = await (await fetchBlob(artifactPath(name))).text();
    const doc = new DOMParser().parseFromString(html, "text/html");
    const folder = name.includes("/") ? name.slice(0, name.lastIndexOf("/") + 1) : "";
    await Promise.all([...doc.querySelectorAll("img[src]")].map(async (img) => {
      const src = img.getAttribute("src");
      if (/^[a-z]+:/i.test(src)) return;
      const target = new URL(src, `http://x/${folder}`).pathname.slice(1);
      if (!names.has(target)) return;
      img.src = URL.createObjectURL(await fetchBlob(artifactPath(target)));
    }));
    for (const a of doc.querySelectorAll("a[href]")) if (!/^(#|[a-z]+:)/i.test(a.getAttribute("href"))) a.removeAttribute("href");
    document.getElementById("report").srcdoc = `<!doctype html>${doc.documentElement.outerHTML}`;
    document.getElementById("report-section").hidden = false;
  } catch (error) {
    status(`report: ${error.message}`, "error");
  }
}

// The recording's cycles (decimated by the service) in the live view's charts, whole.
async function plot(name) {
  plotted = name;
  const section = document.getElementById("plots-section");
  section.hidden = false;
  plots = plots || new LiveCharts(document.getElementById("plots"), { windowS: Infinity, summaryId: "plots-summary" });
  try {
    const series = await get(`/api/jobs/${encodeURIComponent(jobId)}/series/${name.split("/").map(encodeURIComponent).join("/")}`);
    plots.clear();
    plots.push(series);
  } catch (error) {
    document.getElementById("plots-summary").textContent = `${name}: ${error.message}`;
  }
}

function eventItem(e) {
  return el("li", { "data-level": e.level || "" },
    `${typeof e.t_s === "number" ? `t = ${e.t_s.toFixed(3)} s ` : ""}${e.kind || e.level || ""}: ${e.message ?? ""}`);
}

// What the service kept of the job's events (the loop's states, trips, warnings, the stop, the safe
// command, the end), then what the live stream adds while it runs.
let storedEvents = [];
let eventsOfState = null;

async function showEvents(job) {
  if (eventsOfState !== job.state) {
    eventsOfState = job.state;
    try {
      storedEvents = (await get(`/api/jobs/${encodeURIComponent(jobId)}/events?limit=2001`)).events;
      liveEvents.length = 0;
    } catch (error) {
      status(`events: ${error.message}`, "error");
    }
  }
  const trip = job.trip && !storedEvents.some((e) => e.message && e.message.includes(job.trip))
    ? [{ level: "error", kind: "trip", message: job.trip }] : [];
  document.getElementById("events").replaceChildren(...[...storedEvents, ...trip, ...liveEvents].map(eventItem));
}

function render(job) {
  document.title = `Job ${job.id} — HIL rig`;
  document.getElementById("job-heading").textContent = `Job #${job.id}: ${job.kind} ${jobWhat(job)}`;
  const list = document.getElementById("summary");
  list.replaceChildren();
  fact(list, "state", job.state);
  fact(list, "verdict", verdictOf(job));
  fact(list, "trip", job.trip);
  fact(list, "reason", job.reason);
  fact(list, "exit code", job.exit_code);
  fact(list, "queue position", job.queue_position);
  fact(list, "submitted by", job.owner);
  fact(list, "submitted", fmtTime(job.submitted_at));
  fact(list, "started", fmtTime(job.started_at));
  fact(list, "ended", fmtTime(job.ended_at));
  fact(list, "config", job.config);
  fact(list, "controller", job.controller);
  fact(list, "overrides", (job.request && job.request.set || []).join(", "));
  fact(list, "software", job.version);
  document.querySelector("#figures tbody").replaceChildren(...Object.entries(figures(job))
    .filter(([, v]) => v !== null && typeof v !== "object")
    .map(([k, v]) => el("tr", {}, el("th", { scope: "row", text: k }),
      el("td", { text: typeof v === "number" ? fmtNumber(v, 5) : String(v) }))));
  const cases = Array.isArray(job.verdicts) ? job.verdicts : [];
  document.getElementById("cases-section").hidden = cases.length === 0;
  document.querySelector("#cases tbody").replaceChildren(...cases.map((c) => el("tr", { "data-verdict": c.verdict },
    el("th", { scope: "row", text: c.case }), el("td", { text: c.verdict }),
    el("td", { text: mm(c.figures && c.figures.max_abs_error_m) }), el("td", { text: mm(c.figures && c.figures.rms_error_m) }),
    el("td", { text: c.trip || c.error || (c.skipped ? `skipped: ${c.skipped}` : "") }))));
  showEvents(job);
  const artifacts = job.artifacts || [];
  const names = new Set(artifacts.map((a) => a.name));
  document.getElementById("artifacts").replaceChildren(...artifacts.map((a) => el("li", {},
    el("button", { type: "button", class: "link", onclick: () => download(a.name), text: `Download ${a.name}` }),
    ` (${fmtNumber(a.size / 1024, 3)} KiB)`)));
  document.getElementById("review-links").replaceChildren(...artifacts.filter((a) => a.name.endsWith(".mcap")).map((a) =>
    el("li", {}, el("a", { class: "button review", href: `/review.html?id=${encodeURIComponent(job.id)}&name=${encodeURIComponent(a.name)}`,
      text: `Review ${a.name} in Rerun's web viewer` }))));
  const recordings = artifacts.filter((a) => a.name.endsWith(".mcap")).map((a) => a.name);
  const select = document.getElementById("plots-recording");
  if (recordings.length && select.options.length !== recordings.length) {
    select.replaceChildren(...recordings.map((n) => el("option", { value: n, text: n })));
  }
  if (recordings.length && jobEnded(job.state) && plotted === null) plot(recordings[0]);
  // ended: the Plots panel shows the whole recording; the live window of its last seconds would repeat it
  if (recordings.length && jobEnded(job.state)) document.getElementById("live-section").hidden = true;
  const report = artifacts.find((a) => /(^|\/)report\/index\.html$/.test(a.name));
  if (report && reportShown !== report.sha256) showReport(report.name, names, report.sha256);
  document.getElementById("config").textContent = job.config_yaml || "";
  document.getElementById("plan").textContent = job.plan_yaml || "";
  document.getElementById("plan").hidden = document.getElementById("plan-title").hidden = !job.plan_yaml;
  const waiting = job.state === "awaiting_confirmation" && job.question;
  document.getElementById("question").hidden = !waiting;
  document.getElementById("question-text").textContent = waiting ? job.question : "";
  document.getElementById("cancel").hidden = jobEnded(job.state);
  if (!jobEnded(job.state) && job.state !== "queued" && !stopLive) live();
}

function live() {
  document.getElementById("live-section").hidden = false;
  charts = charts || new LiveCharts(document.getElementById("live-chart"));
  stopLive = followJob(jobId, {
    onState: () => load(),
    onEvent: (event) => { liveEvents.push(event); document.getElementById("events").append(eventItem(event)); },
    onCycles: (batch) => charts.push(batch),
    onClose: () => { stopLive = null; load(); },
  });
}

async function load() {
  try {
    render(await get(`/api/jobs/${encodeURIComponent(jobId)}`));
  } catch (error) {
    status(`job ${jobId}: ${error.message}`, "error");
  }
}

async function act(label, call) {
  try {
    await call();
    status(`${label}: done`);
  } catch (error) {
    status(`${label}: ${error.message}`, "error");
  }
  load();
}

startPage("jobs", () => {
  if (!jobId) return status("no job id in the address (job.html?id=N)", "error");
  const cancel = () => act("cancel", () => post(`/api/jobs/${encodeURIComponent(jobId)}/cancel`));
  document.getElementById("cancel").addEventListener("click", cancel);
  document.getElementById("question-cancel").addEventListener("click", cancel);
  document.getElementById("plots-recording").addEventListener("change", (event) => plot(event.target.value));
  document.getElementById("confirm").addEventListener("click", () =>
    act("confirm", () => post(`/api/jobs/${encodeURIComponent(jobId)}/confirm`, { answer: "yes" })));
  load();
});
