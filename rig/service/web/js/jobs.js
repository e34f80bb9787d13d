// The history: filtered, ordered and paged by the server (GET /api/jobs, cursor paging).

import { get, query } from "./api.js";
import { basename, controllerOf, figures, jobLink, jobsOf, tripCount, verdictOf } from "./jobs-common.js";
import { el, fmtNumber, fmtTime, startPage, status } from "./layout.js";

let cursors = [];

function filterParams() {
  const data = new FormData(document.getElementById("filter"));
  const params = {};
  for (const [key, value] of data.entries()) {
    if (!value) continue;
    params[key] = key === "since" || key === "until" ? new Date(value).toISOString() : value;
  }
  return params;
}

function mm(value) {
  return value === undefined || value === null ? "" : fmtNumber(Number(value) * 1e3, 3);
}

export function row(job) {
  const f = figures(job);
  return el("tr", { "data-job-id": job.id },
    el("td", {}, jobLink(job)), el("td", { text: job.kind }), el("td", { text: basename(job.config) }),
    el("td", { text: controllerOf(job) }), el("td", { text: job.state }), el("td", { text: verdictOf(job) }),
    el("td", { text: mm(f.max_abs_error_m) }), el("td", { text: mm(f.rms_error_m) }),
    el("td", { text: tripCount(job) }), el("td", { text: job.owner || "" }),
    el("td", { text: fmtTime(job.submitted_at) }));
}

async function load(cursor) {
  const params = { ...filterParams(), cursor };
  history.replaceState(null, "", query(filterParams()) || location.pathname);
  try {
    const page = await get(`/api/jobs${query(params)}`);
    const jobs = jobsOf(page);
    document.querySelector("#jobs tbody").replaceChildren(...jobs.map(row));
    const next = page.next_cursor ?? null;
    const button = document.getElementById("next-page");
    button.disabled = !next;
    button.dataset.cursor = next || "";
    document.getElementById("page-info").textContent = `page ${cursors.length + 1}, ${jobs.length} jobs`;
    status("");
  } catch (error) {
    status(`history: ${error.message}`, "error");
  }
}

startPage("jobs", () => {
  const form = document.getElementById("filter");
  const initial = new URLSearchParams(location.search);
  for (const [key, value] of initial.entries()) {
    const input = form.elements.namedItem(key);
    if (input && key !== "since" && key !== "until") input.value = value;
  }
  form.addEventListener("submit", (event) => { event.preventDefault(); cursors = []; load(); });
  document.getElementById("first-page").addEventListener("click", () => { cursors = []; load(); });
  document.getElementById("next-page").addEventListener("click", (event) => {
    cursors.push(event.currentTarget.dataset.cursor);
    load(cursors[cursors.length - 1]);
  });
  load();
});
