// One job: its figures, cases, events, artifacts (fetched with the bearer header), report, config,
// the commissioning question, and "review" in Rerun's web viewer.

import { fetchBlob, get, post } from "./api.js";
import { LiveCharts } from "./chart.js";
import { figures, jobWhat } from "./jobs-common.js";
import { el, fmtNumber, fmtTime, startPage, status } from "./layout.js";
import { followJob, jobEnded } from "./live.js";

const jobId = new URLSearchParams(location.search).get("id");
let charts = null;
let stopLive = null;

function fact(list, term, value) {
  if (value === undefined || value === null || value === "") return;
  list.append(el("dt", { text: term }), el("dd", { text: value }));
}

function artifactsOf(job) {
  const items = job.artifacts || [];
  return Array.isArray(items) ? items : Object.entries(items).map(([name, meta]) => ({ name, ...meta }));
}

function isRecording(name) {
  return name.endsWith(".mcap");
}

async function download(name) {
  try {
    const blob = await fetchBlob(`/api/jobs/${encodeURIComponent(jobId)}/artifacts/${encodeURIComponent(name)}`);
    const url = URL.createObjectURL(blob);
    const a = el("a", { href: url, download: name.split("/").pop() });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  } catch (error) {
    status(`${name}: ${error.message}`, "error");
  }
}

async function showReport(name) {
  try {
    const blob = await fetchBlob(`/api/jobs/${encodeURIComponent(jobId)}/artifacts/${encodeURIComponent(name)}`);
    document.getElementById("report").srcdoc = await blob.text();
    document.getElementById("report-section").hidden = false;
  } catch (error) {
    status(`report: ${error.message}`, "error");
  }
}

function render(job) {
  document.title = `Job ${job.id} — HIL rig`;
  document.getElementById("job-heading").textContent = `Job #${job.id}: ${job.kind} ${jobWhat(job)}`;
  const list = document.getElementById("summary");
  list.replaceChildren();
  fact(list, "state", job.state);
  fact(list, "reason", job.reason);
  fact(list, "verdict", job.verdict ?? figures(job).verdict);
  fact(list, "exit code", job.exit_code);
  fact(list, "submitted by", job.submitted_by || job.who);
  fact(list, "submitted", fmtTime(job.submitted_at || job.created_at));
  fact(list, "started", fmtTime(job.started_at));
  fact(list, "ended", fmtTime(job.ended_at || job.finished_at));
  fact(list, "software", job.version);
  const f = figures(job);
  document.querySelector("#figures tbody").replaceChildren(...Object.entries(f)
    .filter(([, v]) => typeof v !== "object" || v === null)
    .map(([k, v]) => el("tr", {}, el("th", { scope: "row", text: k }), el("td", { text: typeof v === "number" ? fmtNumber(v, 5) : String(v) }))));
  const cases = job.cases || job.verdicts || [];
  const caseRows = (Array.isArray(cases) ? cases : Object.entries(cases).map(([name, v]) => ({ name, ...(typeof v === "object" ? v : { verdict: v }) })))
    .map((c) => el("tr", { "data-verdict": c.verdict }, el("th", { scope: "row", text: c.name || c.case }),
      el("td", { text: c.verdict ?? (c.passed ? "pass" : "fail") }), el("td", { text: c.reason || c.message || "" })));
  document.getElementById("cases-section").hidden = caseRows.length === 0;
  document.querySelector("#cases tbody").replaceChildren(...caseRows);
  const events = [...(job.trips || []), ...(job.events || [])];
  document.getElementById("events").replaceChildren(...events.map((e) => el("li", { "data-level": e.level || "" },
    typeof e === "string" ? e : `${e.t_s !== undefined ? `t = ${Number(e.t_s).toFixed(3)} s ` : ""}${e.kind || e.level || ""}: ${e.message ?? ""}`)));
  const artifacts = artifactsOf(job);
  document.getElementById("artifacts").replaceChildren(...artifacts.map((a) => el("li", {},
    el("button", { type: "button", class: "link", onclick: () => download(a.name), text: `Download ${a.name}` }),
    a.size !== undefined ? ` (${fmtNumber(a.size / 1024, 3)} KiB)` : "")));
  const recording = artifacts.find((a) => isRecording(a.name));
  const review = document.getElementById("review-link");
  review.hidden = !recording;
  if (recording) review.href = `/review.html?id=${encodeURIComponent(job.id)}&name=${encodeURIComponent(recording.name)}`;
  const report = artifacts.find((a) => a.name.endsWith(".html"));
  if (report && document.getElementById("report-section").hidden) showReport(report.name);
  document.getElementById("config").textContent = job.config_yaml || job.config_text || (typeof job.config === "string" ? job.config : JSON.stringify(job.config ?? {}, null, 2));
  const question = job.question || job.prompt;
  document.getElementById("question").hidden = !(question && job.state === "awaiting_confirmation");
  document.getElementById("question-text").textContent = question || "";
  document.getElementById("cancel").hidden = jobEnded(job.state);
  if (!jobEnded(job.state) && job.state !== "queued" && !stopLive) live();
}

function live() {
  document.getElementById("live-section").hidden = false;
  charts = charts || new LiveCharts(document.getElementById("live-chart"));
  stopLive = followJob(jobId, {
    onState: () => load(),
    onEvent: () => load(),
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
  document.getElementById("confirm").addEventListener("click", () => act("confirm", () => post(`/api/jobs/${encodeURIComponent(jobId)}/confirm`)));
  load();
});
