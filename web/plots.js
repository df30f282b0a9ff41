// Small SVG plots drawn in the browser where the data changes with the user's choice: the
// scores scatter of two chosen modes and a fit's coefficients in standard deviations. The
// model's fixed charts come from the server's chart endpoints.

const NS = "http://www.w3.org/2000/svg";

function el(name, attrs, parent) {
  const e = document.createElementNS(NS, name);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

function text(parent, x, y, s, attrs) {
  const t = el("text", Object.assign({ x, y, "font-size": 11 }, attrs || {}), parent);
  t.textContent = s;
  return t;
}

function niceTicks(lo, hi, n) {
  const span = Math.max(hi - lo, 1e-12);
  const raw = span / n;
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw);
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9 * step; v += step) out.push(+v.toFixed(10));
  return out;
}

function frame(width, height) {
  const svg = el("svg", { viewBox: `0 0 ${width} ${height}`, width, height, class: "plot" });
  return svg;
}

/** Scatter of points [{x, y, label}] with axes; returns the <svg>. */
export function scatter(points, xLabel, yLabel, width = 420, height = 320) {
  const svg = frame(width, height);
  const m = { l: 48, r: 12, t: 12, b: 40 };
  const xs = points.map((p) => p.x), ys = points.map((p) => p.y);
  const lim = Math.max(1, ...xs.map(Math.abs), ...ys.map(Math.abs)) * 1.15;
  const sx = (x) => m.l + ((x + lim) / (2 * lim)) * (width - m.l - m.r);
  const sy = (y) => height - m.b - ((y + lim) / (2 * lim)) * (height - m.t - m.b);
  for (const t of niceTicks(-lim, lim, 6)) {
    el("line", { x1: sx(t), x2: sx(t), y1: m.t, y2: height - m.b, class: "grid" }, svg);
    el("line", { x1: m.l, x2: width - m.r, y1: sy(t), y2: sy(t), class: "grid" }, svg);
    text(svg, sx(t), height - m.b + 14, t, { "text-anchor": "middle" });
    text(svg, m.l - 6, sy(t) + 4, t, { "text-anchor": "end" });
  }
  el("line", { x1: sx(0), x2: sx(0), y1: m.t, y2: height - m.b, class: "axis" }, svg);
  el("line", { x1: m.l, x2: width - m.r, y1: sy(0), y2: sy(0), class: "axis" }, svg);
  text(svg, (m.l + width - m.r) / 2, height - 6, xLabel, { "text-anchor": "middle" });
  text(svg, 12, (m.t + height - m.b) / 2, yLabel, { "text-anchor": "middle", transform: `rotate(-90 12 ${(m.t + height - m.b) / 2})` });
  for (const p of points) {
    const c = el("circle", { cx: sx(p.x), cy: sy(p.y), r: 5, class: "dot" }, svg);
    el("title", {}, c).textContent = `${p.label}: (${p.x.toFixed(2)}, ${p.y.toFixed(2)}) sd`;
  }
  return svg;
}

/** Horizontal bars of signed values (sd) with labels, -3..3 sd guide lines. */
export function signedBars(values, labels, width = 420) {
  const row = 20;
  const height = 30 + row * values.length;
  const svg = frame(width, height);
  const m = { l: 70, r: 16 };
  const lim = Math.max(3, ...values.map(Math.abs));
  const sx = (x) => m.l + ((x + lim) / (2 * lim)) * (width - m.l - m.r);
  for (const t of [-3, -2, -1, 0, 1, 2, 3]) {
    el("line", { x1: sx(t), x2: sx(t), y1: 4, y2: height - 22, class: t === 0 ? "axis" : "grid" }, svg);
    text(svg, sx(t), height - 8, t + " sd", { "text-anchor": "middle" });
  }
  values.forEach((v, i) => {
    const y = 6 + i * row;
    el("rect", { x: Math.min(sx(0), sx(v)), y, width: Math.abs(sx(v) - sx(0)), height: row - 6, class: Math.abs(v) > 3 ? "bar warn" : "bar" }, svg);
    text(svg, m.l - 6, y + row - 9, labels[i], { "text-anchor": "end" });
  });
  return svg;
}
