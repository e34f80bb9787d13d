// The calibration history: mass, static/Coulomb/viscous friction, valve null and dead band of every
// commissioning job (GET /api/calibrations, oldest first), with the change since the previous one.

import { get } from "./api.js";
import { linePlot } from "./chart.js";
import { el, fmtNumber, fmtTime, startPage, status } from "./layout.js";

// config key -> label, display scale, unit
export const QUANTITIES = [
  ["plant.mass_kg", "mass", 1, "kg"],
  ["plant.friction.static_n", "static friction", 1, "N"],
  ["plant.friction.coulomb_n", "Coulomb friction", 1, "N"],
  ["plant.friction.viscous_nspm", "viscous friction", 1, "N s/m"],
  ["plant.valve.null_offset_m", "valve null", 1e6, "µm"],
  ["plant.valve.dead_band_m", "valve dead band", 1e6, "µm"],
];

function change(value, before, scale) {
  if (before === undefined) return "";
  const delta = (value - before) * scale;
  return ` (${delta >= 0 ? "+" : ""}${fmtNumber(delta, 3)})`;
}

startPage("calibration", async () => {
  let items;
  try {
    items = (await get("/api/calibrations")).calibrations;
  } catch (error) {
    return status(`calibrations: ${error.message}`, "error");
  }
  const present = QUANTITIES.filter(([key]) => items.some((c) => typeof c.values[key] === "number"));
  const headRow = document.querySelector("#calibration thead tr");
  for (const [, label, , unit] of present) headRow.append(el("th", { scope: "col", text: `${label} [${unit}]` }));
  const previous = {};
  document.querySelector("#calibration tbody").replaceChildren(...items.map((c) => el("tr", { "data-job-id": c.job },
    el("td", {}, el("a", { href: `/job.html?id=${encodeURIComponent(c.job)}`, text: `#${c.job}` })),
    el("td", { text: fmtTime(c.at) }), el("td", { text: c.step || "" }),
    ...present.map(([key, , scale]) => {
      const value = c.values[key];
      if (typeof value !== "number") return el("td", {});
      const text = `${fmtNumber(value * scale, 4)}${change(value, previous[key], scale)}`;
      previous[key] = value;
      return el("td", { "data-key": key, text });
    }))));
  status(items.length ? `${items.length} commissioning jobs` : "no commissioning job has identified anything yet");
  const plots = document.getElementById("calibration-plots");
  const x = items.map((_, i) => i + 1);
  for (const [key, label, scale, unit] of present) {
    linePlot(plots, { title: `${label} [${unit}]`, xLabel: "commissioning (oldest first)", width: 420, height: 200,
      points: true, xSteps: true, legend: false, series: [{ label }], x,
      ys: [items.map((c) => (typeof c.values[key] === "number" ? c.values[key] * scale : null))] });
  }
});
