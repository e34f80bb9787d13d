// Strip charts over uPlot: the last `windowS` seconds of the live `cycles` batches, redrawn once per
// animation frame at most (the stream brings <= 50 batches/s; drawing each would be wasted work).

import uPlot from "../vendor/uplot/uPlot.esm.js";

const COLORS = { reference: "#777777", position: "#1f77b4", error: "#d62728", a: "#1f77b4", b: "#d62728",
  command: "#ff7f0e" };

// A flat series (a valve held at 0 while the sensors are read) gets a range of 10 % around its value, or
// `zeroSpan` around 0: uPlot's own range for it ran to 100000. No data yet: `empty` (in the axis's SI
// unit, so an empty pressure chart reads 0-10 bar, not 0.0 / -0.0).
function yRange({ empty = [-1e-3, 1e-3], zeroSpan = 1e-3 } = {}) {
  return (_u, min, max) => {
    if (min === null || max === null) return empty;
    if (max - min < 1e-12) {
      const span = Math.abs(min) > 0 ? Math.abs(min) * 0.1 : zeroSpan;
      return [min - span, max + span];
    }
    return uPlot.rangeNum(min, max, 0.1, true);
  };
}

const MM_RANGE = yRange();
const BAR_RANGE = yRange({ empty: [0, 10e5], zeroSpan: 0.1e5 });

function opts(title, series, width, axes, range = MM_RANGE) {
  return {
    title, width, height: 190, legend: { live: false },
    scales: { x: { time: false }, y: { range }, e: { range } },
    series: [{ label: "t [s]" }, ...series],
    axes: axes || [{ label: "t [s]" }, {}],
    cursor: { drag: { x: false, y: false } },
  };
}

// The live stream's field names, with the spellings a batch may use (column-wise or one object per cycle).
const FIELDS = {
  t_s: ["t_s", "t"],
  reference: ["reference", "reference_m", "theta1_m"],
  position: ["position", "position_m"],
  error: ["error", "error_m"],
  pressure_a: ["pressure_a", "pressure_a_pa"],
  pressure_b: ["pressure_b", "pressure_b_pa"],
  command: ["command", "command_m", "command_a_m", "spool_m", "sent_a_m"],
};

function pick(source, names) {
  for (const name of names) if (source[name] !== undefined) return source[name];
  if (source.pressures && names[0].startsWith("pressure_")) {
    const side = names[0].slice(-1);
    return source.pressures[side] ?? source.pressures[names[0]];
  }
  return undefined;
}

// The service's {fields: [...], samples: [[...], ...]}, or {t_s: [...], ...}, or [{t_s, ...}, ...]
// -> columns of equal length.
export function batchColumns(batch) {
  if (batch && Array.isArray(batch.fields) && Array.isArray(batch.samples)) {
    const { fields, samples } = batch;
    batch = samples.map((sample) => Object.fromEntries(fields.map((name, i) => [name, sample[i]])));
  }
  const rows = Array.isArray(batch) ? batch : Array.isArray(batch.cycles) ? batch.cycles : null;
  const out = {};
  if (rows) {
    for (const key of Object.keys(FIELDS)) out[key] = rows.map((row) => toNumber(pick(row, FIELDS[key])));
  } else {
    const n = (pick(batch, FIELDS.t_s) || []).length;
    for (const key of Object.keys(FIELDS)) {
      const column = pick(batch, FIELDS[key]);
      out[key] = Array.isArray(column) ? column.map(toNumber) : new Array(n).fill(null);
    }
  }
  if (out.error.every((v) => v === null)) {
    out.error = out.position.map((p, i) => (p === null || out.reference[i] === null ? null : p - out.reference[i]));
  }
  return out;
}

function toNumber(value) {
  return value === null || value === undefined || Number.isNaN(Number(value)) ? null : Number(value);
}

export class LiveCharts {
  constructor(root, { windowS = 10, summaryId = "live-summary" } = {}) {
    this.root = root;
    this.summaryId = summaryId;
    this.windowS = windowS;
    this.received = 0;
    this.columns = Object.fromEntries(Object.keys(FIELDS).map((k) => [k, []]));
    const width = Math.max(320, root.clientWidth || 800);
    const mm = (u, values) => values.map((v) => (v * 1e3).toFixed(1));
    const mmAxis = { label: "[mm]", values: mm };
    this.tracking = new uPlot(opts("Position, reference [mm] and error [mm]", [
      { label: "reference", stroke: COLORS.reference, value: (u, v) => (v == null ? "" : (v * 1e3).toFixed(2)) },
      { label: "position", stroke: COLORS.position, width: 2, value: (u, v) => (v == null ? "" : (v * 1e3).toFixed(2)) },
      { label: "error", stroke: COLORS.error, scale: "e", value: (u, v) => (v == null ? "" : (v * 1e3).toFixed(2)) },
    ], width, [{ label: "t [s]" }, mmAxis, { scale: "e", side: 1, label: "error [mm]", values: mm, grid: { show: false } }]),
    [[], [], [], []], this.box("chart-tracking"));
    this.pressures = new uPlot(opts("Chamber pressures [bar]", [
      { label: "A", stroke: COLORS.a }, { label: "B", stroke: COLORS.b },
    ], width, [{ label: "t [s]" }, { label: "[bar]", values: (u, vs) => vs.map((v) => (v / 1e5).toFixed(1)) }], BAR_RANGE),
    [[], [], []], this.box("chart-pressures"));
    this.command = new uPlot(opts("Valve command [mm]", [{ label: "spool", stroke: COLORS.command }], width,
      [{ label: "t [s]" }, mmAxis]), [[], []], this.box("chart-command"));
    this.pending = false;
    this.observer = new ResizeObserver(() => this.resize());
    this.observer.observe(root);
  }

  box(id) {
    const div = document.createElement("div");
    div.id = id;
    div.className = "chart";
    this.root.append(div);
    return div;
  }

  resize() {
    const width = Math.max(320, this.root.clientWidth);
    for (const plot of [this.tracking, this.pressures, this.command]) plot.setSize({ width, height: 190 });
  }

  clear() {
    for (const key of Object.keys(this.columns)) this.columns[key] = [];
    this.received = 0;
    this.root.dataset.received = "0";
    this.schedule();
  }

  push(batch) {
    const add = batchColumns(batch);
    const n = add.t_s.length;
    if (!n) return;
    const had = this.columns.t_s;
    if (had.length && add.t_s[0] < had[had.length - 1]) {   // a new motion (commissioning): its own chart
      for (const key of Object.keys(this.columns)) this.columns[key] = [];
    }
    for (const key of Object.keys(this.columns)) this.columns[key].push(...add[key]);
    this.received += n;
    this.root.dataset.received = String(this.received);   // counted as it arrives, drawn or not (a hidden tab)
    const last = this.columns.t_s[this.columns.t_s.length - 1];
    let drop = 0;
    while (drop < this.columns.t_s.length && this.columns.t_s[drop] < last - this.windowS) drop++;
    if (drop) for (const key of Object.keys(this.columns)) this.columns[key].splice(0, drop);
    this.schedule();
  }

  schedule() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      this.draw();
    });
  }

  draw() {
    const started = performance.now();
    const c = this.columns;
    this.tracking.setData([c.t_s, c.reference, c.position, c.error]);
    this.pressures.setData([c.t_s, c.pressure_a, c.pressure_b]);
    this.command.setData([c.t_s, c.command]);
    this.drawMs = (this.drawMs || 0) + performance.now() - started;   // what the redraws cost (bench/web.py)
    this.root.dataset.drawMs = this.drawMs.toFixed(1);
    // for people with a screen reader and for the browser tests: what the chart holds
    // the last sample that has a position (a recording's final cycle may have none: null)
    let last = c.position.length - 1;
    while (last >= 0 && (c.position[last] === null || c.position[last] === undefined)) last--;
    const lastPosition = last >= 0 ? c.position[last] : null;
    this.frames = (this.frames || 0) + 1;
    this.root.dataset.frames = String(this.frames);
    this.root.dataset.points = String(c.t_s.length);
    this.root.dataset.lastT = c.t_s.length ? String(c.t_s[c.t_s.length - 1]) : "";
    this.root.dataset.lastPosition = lastPosition === null ? "" : String(lastPosition);
    const label = document.getElementById(this.summaryId);
    if (label) {
      label.textContent = lastPosition === null ? "no cycles yet"
        : `t = ${c.t_s[last].toFixed(2)} s, position ${(lastPosition * 1e3).toFixed(2)} mm, ` +
          `reference ${(Number(c.reference[last]) * 1e3).toFixed(2)} mm (${this.received} points)`;
    }
  }
}

// A static plot (job page, trends, calibration): x and named y series.
// xSteps: x is a count (the n-th job): ticks on whole numbers only.
export function linePlot(target, { title, xLabel, series, x, ys, width, height = 240, points = false, xTime = false,
  xSteps = false, legend = true, hooks }) {
  const div = document.createElement("div");
  div.className = "chart";
  target.append(div);
  const palette = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#777777"];
  return new uPlot({
    title, width: width || Math.max(320, target.clientWidth || 800), height,
    scales: { x: { time: xTime } },
    series: [{ label: xLabel }, ...series.map((s, i) => ({
      stroke: s.stroke || palette[i % palette.length], width: s.width ?? (points ? 0 : 1.5), label: s.label,
      points: s.points || (points ? { show: true, size: 7, fill: palette[i % palette.length] } : { show: false }),
      dash: s.dash, paths: s.paths,
    }))],
    axes: [xSteps ? { label: xLabel, incrs: [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000], values: (u, vs) => vs.map(String) }
      : { label: xLabel }, {}],
    legend: { show: legend, live: false },
    hooks,
  }, [x, ...ys], div);
}
