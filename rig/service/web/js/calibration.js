// The calibration history: mass, static/Coulomb/viscous friction, valve null and dead band of every
// commissioning job, with the change since the previous one.

import { get, query } from "./api.js";
import { linePlot } from "./chart.js";
import { jobLink, jobsOf } from "./jobs-common.js";
import { el, fmtNumber, fmtTime, startPage, status } from "./layout.js";

// config key -> [label, scale, unit]
export const QUANTITIES = [
  ["plant.mass_kg", "mass", 1, "kg"],
  ["plant.friction.static_n", "static friction", 1, "N"],
  ["plant.friction.coulomb_n", "Coulomb friction", 1, "N"],
  ["plant.friction.viscous_nspm", "viscous friction", 1, "N s/m"],
  ["plant.valve.null_offset_m", "valve null", 1e6, "µm"],
  ["plant.valve.dead_band_m", "valve dead band", 1e6, "µm"],
];

function lookup(source, dotted) {
  if (!source || typeof source !== "object") return undefined;
  if (source[dotted] !== undefined) return source[dotted];
  let node = source;
  for (const part of dotted.split(".")) {
    if (!node || typeof node !== "object" || !(part in node)) return undefined;
    node = node[part];
  }
  return node;
}

// The job's identified values, wherever the service keeps them (its calibration overlay or its figures).
export function calibrationOf(job) {
  const sources = [job.calibration, job.overlay, job.figures && job.figures.calibration, job.figures];
  const values = {};
  for (const [key] of QUANTITIES) {
    for (const source of sources) {
      const value = lookup(source, key) ?? lookup(source, key.split(".").pop());
      if (typeof value === "number") { values[key] = value; break; }
    }
  }
  return values;
}

async function commissioningJobs() {
  const jobs = [];
  let cursor;
  for (let page = 0; page < 20; page++) {
    const answer = await get(`/api/jobs${query({ kind: "commission", limit: 100, cursor })}`);
    jobs.push(...jobsOf(answer));
    cursor = answer.next_cursor;
    if (!cursor) break;
  }
  return jobs.reverse(); // oldest first
}

startPage("calibration", async () => {
  let jobs;
  try {
    jobs = (await commissioningJobs()).map((job) => ({ job, values: calibrationOf(job) }))
      .filter(({ values }) => Object.keys(values).length > 0);
  } catch (error) {
    return status(`history: ${error.message}`, "error");
  }
  const present = QUANTITIES.filter(([key]) => jobs.some(({ values }) => key in values));
  const headRow = document.querySelector("#calibration thead tr");
  for (const [, label, , unit] of present) headRow.append(el("th", { scope: "col", text: `${label} [${unit}]` }));
  const previous = {};
  const rows = jobs.map(({ job, values }) => {
    const cells = present.map(([key, , scale]) => {
      const value = values[key];
      if (value === undefined) return el("td", {});
      const change = previous[key] === undefined ? "" : ` (${value - previous[key] >= 0 ? "+" : ""}${fmtNumber((value - previous[key]) * scale, 3)})`;
      previous[key] = value;
      return el("td", { "data-key": key, text: `${fmtNumber(value * scale, 4)}${change}` });
    });
    return el("tr", { "data-job-id": job.id }, el("td", {}, jobLink(job)),
      el("td", { text: fmtTime(job.ended_at || job.submitted_at || job.created_at) }),
      el("td", { text: (job.spec && job.spec.step) || job.step || "" }), ...cells);
  });
  document.querySelector("#calibration tbody").replaceChildren(...rows);
  status(jobs.length ? `${jobs.length} commissioning jobs` : "no commissioning job has identified anything yet");
  const plots = document.getElementById("calibration-plots");
  const x = jobs.map(({ job }) => Date.parse(job.ended_at || job.submitted_at || job.created_at) / 1000);
  for (const [key, label, scale, unit] of present) {
    linePlot(plots, { title: `${label} [${unit}]`, xLabel: "when", xTime: true, width: 420, height: 200, points: true,
      series: [{ label }], x, ys: [jobs.map(({ values }) => (values[key] === undefined ? null : values[key] * scale))] });
  }
});
