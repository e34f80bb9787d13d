// How a job is named and linked on every page.

import { el } from "./layout.js";

export function jobHref(job) {
  return `/job.html?id=${encodeURIComponent(job.id)}`;
}

export function jobLink(job) {
  return el("a", { href: jobHref(job), text: `#${job.id}` });
}

export function jobWhat(job) {
  const spec = job.spec || job.request || job;
  const parts = [spec.config, spec.plan, spec.step, spec.target && `target ${spec.target}`];
  return parts.filter(Boolean).map((p) => String(p).split("/").pop()).join(" ");
}

export function figures(job) {
  return job.figures || job.summary || {};
}

export function jobsOf(page) {
  return Array.isArray(page) ? page : page.jobs || page.items || [];
}
