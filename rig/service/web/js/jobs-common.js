// How a job (the API's job JSON) is named, linked and summed up on every page.

import { el } from "./layout.js";

export function jobHref(job) {
  return `/job.html?id=${encodeURIComponent(job.id)}`;
}

export function jobLink(job) {
  return el("a", { href: jobHref(job), text: `#${job.id}` });
}

export function basename(path) {
  return String(path || "").split("/").pop();
}

// What the job runs beyond its kind: the plan and target, the commissioning step, the overrides.
export function jobWhat(job) {
  const request = job.request || {};
  const parts = [request.plan && basename(request.plan), request.plan_name, request.target && `on ${request.target}`,
    request.step && `step ${request.step}`, request.sim && "(model)", request.duration_s && `${request.duration_s} s`];
  return parts.filter(Boolean).join(" ");
}

export function figures(job) {
  return job.summary && typeof job.summary === "object" ? job.summary : {};
}

// The law and its friction compensation, as the service recorded them at submission.
export function controllerOf(job) {
  return job.controller || "";
}

// pass / fail per the job's end: a plan's counts, a run's trip, or the state it ended in.
export function verdictOf(job) {
  const f = figures(job);
  if (job.kind === "test" && typeof f.tests === "number") {
    const bad = (f.failed || 0) + (f.errors || 0);
    return bad ? `${bad} of ${f.tests} failed` : `${f.tests - (f.skipped || 0)} of ${f.tests} passed`;
  }
  if (job.trip) return "tripped";
  return { succeeded: "pass", failed: "fail", error: "error" }[job.state] || "";
}

export function tripCount(job) {
  if (Array.isArray(job.verdicts)) return job.verdicts.filter((v) => v.trip).length;
  return job.trip ? 1 : 0;
}

export function jobsOf(page) {
  return Array.isArray(page) ? page : page.jobs || [];
}
