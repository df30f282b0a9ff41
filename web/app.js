// The dashboard: meshes (reports, upload, preprocessing stages, parametrization), jobs (live
// progress), models (mean and modes in 3D, charts, scores, sampling, fitting) and fits
// (distances both ways, coefficients, downloads), each a view of the public v1 API.

import * as api from "./api.js";
import { Camera, Viewer, colorsOf, meshArrays, uniformColors } from "./viewer.js";
import { scatter, signedBars } from "./plots.js";

const main = document.getElementById("main");
const banner = document.getElementById("banner");
let generation = 0; // bumped on every navigation; stale async work checks it
let aborter = new AbortController(); // aborts the job streams of the page being left

// ---------- small DOM helpers ----------

function h(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (k === "class") e.className = v;
    else e.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    e.appendChild(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return e;
}

const fmt = (v, d = 2) => (v === null || v === undefined || !Number.isFinite(Number(v)) ? "-" : Number(v).toFixed(d));
const short = (id) => (id ? id.slice(0, 8) : "-");
const when = (t) => (t ? new Date(t).toLocaleString() : "-");

function showError(e) {
  const text = e instanceof api.ApiError ? e.describe() : String(e && e.message ? e.message : e);
  banner.textContent = text;
  banner.hidden = false;
}

function clearError() {
  banner.hidden = true;
  banner.textContent = "";
}

function problemText(e) {
  return e instanceof api.ApiError ? e.describe() : String(e && e.message ? e.message : e);
}

/** Runs an async page action, showing its failure in the banner. */
function guarded(f) {
  return async (...args) => {
    try {
      clearError();
      await f(...args);
    } catch (e) {
      if (e && e.name === "AbortError") return;
      showError(e);
    }
  };
}

// ---------- the API key ----------

const keyInput = document.getElementById("api-key");
const keyState = document.getElementById("key-state");
function showKeyState() {
  keyState.textContent = api.apiKey() ? "key set for this session" : "no key";
}
document.getElementById("key-form").addEventListener("submit", (e) => {
  e.preventDefault();
  api.setApiKey(keyInput.value);
  keyInput.value = "";
  showKeyState();
  route();
});
api.onKeyNeeded(() => {
  keyState.textContent = "this server needs an API key";
  keyInput.focus();
});
showKeyState();

// ---------- jobs: a live progress bar ----------

const TERMINAL = new Set(["succeeded", "failed", "cancelled"]);

/**
 * A progress bar that follows job `job` on its SSE stream: state, stage, progress, the ETA
 * where the job gives one, a cancel button and the error in the problem's words. `onEnd(job)`
 * runs once when it ends.
 */
function jobBar(job, onEnd) {
  const bar = h("progress", { max: 1, value: job.progress || 0, "data-job": job.id });
  const state = h("span", { class: "state" });
  const stage = h("span", { class: "stage" });
  const err = h("div", { class: "problem" });
  const cancel = h("button", { type: "button", class: "cancel" }, "Cancel");
  const box = h("div", { class: "job", "data-job-id": job.id }, h("code", {}, job.kind + " " + short(job.id)), " ", bar, " ", state, " ", stage, " ", cancel, err);
  let ended = false;
  const show = (j) => {
    bar.value = j.progress || 0;
    box.dataset.state = j.state;
    state.textContent = j.state + " " + Math.round(100 * (j.progress || 0)) + " %";
    state.className = "state " + (j.state === "failed" ? "problem" : j.state === "succeeded" ? "ok" : "");
    const eta = j.eta_seconds ?? j.eta;
    stage.textContent = (j.stage ? "stage: " + j.stage : "") + (Number.isFinite(eta) ? " (about " + Math.ceil(eta) + " s left)" : "");
    err.textContent = j.error ? j.error.message + " (" + j.error.code + ")" : "";
    cancel.hidden = TERMINAL.has(j.state);
    if (TERMINAL.has(j.state) && !ended) {
      ended = true;
      if (onEnd) onEnd(j);
    }
  };
  cancel.addEventListener("click", async () => {
    try {
      show(await api.postJson("/v1/jobs/" + job.id + "/cancel"));
    } catch (e) {
      err.textContent = problemText(e);
    }
  });
  show(job);
  if (!TERMINAL.has(job.state)) {
    const signal = aborter.signal;
    api.followJob(job.id, show, signal).then((last) => {
      if (last && !TERMINAL.has(last.state) && !signal.aborted) {
        // The stream ended early (server restart): read the job once more.
        api.getJson("/v1/jobs/" + job.id).then(show).catch((e) => (err.textContent = problemText(e)));
      }
    }).catch((e) => {
      if (e.name !== "AbortError") err.textContent = problemText(e);
    });
  }
  return box;
}

// ---------- meshes ----------

function problemsOf(m) {
  const p = [];
  if (m.components > 1) p.push(m.components + " components");
  if (m.non_manifold_edges) p.push(m.non_manifold_edges + " non-manifold edges");
  if (m.non_manifold_vertices) p.push(m.non_manifold_vertices + " non-manifold vertices");
  if (m.degenerate_faces) p.push(m.degenerate_faces + " degenerate faces");
  if (m.duplicate_vertices) p.push(m.duplicate_vertices + " duplicate vertices");
  const holes = Math.max(0, (m.boundary_loops || []).length - 2);
  if (holes) p.push(holes + " holes besides the two ends");
  return p.length ? p.join(", ") : "none";
}

async function meshesPage() {
  const input = h("input", { type: "file", multiple: true, id: "file-input", hidden: true });
  const uploads = h("div", { id: "uploads" });
  const zone = h("div", { class: "dropzone", id: "dropzone" },
    "Drop mesh files here (OBJ, STL, PLY, VTK, NIfTI, NRRD) or ",
    h("button", { type: "button", onclick: () => input.click() }, "choose files"), input, uploads);
  const tableBox = h("div", { id: "mesh-table" });
  main.replaceChildren(h("h2", {}, "Meshes"), zone, tableBox);

  const refresh = guarded(async () => {
    const list = await api.getJson("/v1/meshes?limit=200");
    const rows = list.items.map((m) =>
      h("tr", { class: "clickable", "data-mesh-id": m.id, onclick: () => (location.hash = "#/meshes/" + m.id) },
        h("td", {}, m.name || short(m.id)), h("td", {}, m.format),
        h("td", { class: "num" }, m.vertices), h("td", { class: "num" }, m.faces),
        h("td", { class: "num" }, m.components),
        h("td", {}, (m.boundary_loops || []).length + " (" + (m.boundary_loops || []).map((l) => fmt(l.length, 0)).join(", ") + " mm)"),
        h("td", { class: "num" }, fmt(m.area, 0)),
        h("td", {}, problemsOf(m)), h("td", {}, when(m.created_at))));
    tableBox.replaceChildren(h("table", {},
      h("thead", {}, h("tr", {}, ["name", "format", "vertices", "faces", "components", "boundary loops", "area (mm²)", "problems", "uploaded"].map((t) => h("th", {}, t)))),
      h("tbody", {}, rows)));
    if (!rows.length) tableBox.appendChild(h("p", { class: "muted" }, "No meshes yet."));
  });

  const send = async (files) => {
    const jobs = [...files].map(async (file) => {
      const bar = h("progress", { max: 1, value: 0 });
      const note = h("span", {});
      uploads.appendChild(h("div", { class: "upload" }, file.name + " ", bar, " ", note));
      try {
        const m = await api.uploadMesh(file, (p) => (bar.value = p));
        note.textContent = "uploaded: " + m.vertices + " vertices, " + m.faces + " faces";
        note.className = "ok";
      } catch (e) {
        note.textContent = problemText(e);
        note.className = "problem";
      }
    });
    await Promise.all(jobs);
    await refresh();
  };
  input.addEventListener("change", () => send(input.files));
  zone.addEventListener("dragover", (e) => {
    e.preventDefault();
    zone.classList.add("over");
  });
  zone.addEventListener("dragleave", () => zone.classList.remove("over"));
  zone.addEventListener("drop", (e) => {
    e.preventDefault();
    zone.classList.remove("over");
    send(e.dataTransfer.files);
  });
  await refresh();
}

/** A viewer on a canvas appended to `parent`. */
function viewerIn(parent, camera, cls = "view") {
  const canvas = h("canvas", { class: cls });
  parent.appendChild(canvas);
  return new Viewer(canvas, camera);
}

async function meshJson(path) {
  return meshArrays(await api.getJson(path));
}

/** Flat-shaded copy of a grid mesh coloured as a checkerboard of `squares` cells per side. */
function checkerboard(positions, nu, nv, squares = 10) {
  const tris = [];
  for (let i = 0; i + 1 < nu; i++) {
    for (let j = 0; j + 1 < nv; j++) {
      const a = i * nv + j, b = (i + 1) * nv + j, c = (i + 1) * nv + j + 1, d = i * nv + j + 1;
      const cu = Math.floor(((i + 0.5) / (nu - 1)) * squares), cv = Math.floor(((j + 0.5) / (nv - 1)) * squares);
      const col = (cu + cv) % 2 ? [0.93, 0.93, 0.9] : [0.75, 0.16, 0.15];
      tris.push([a, b, c, col], [a, c, d, col]);
    }
  }
  const p = new Float32Array(tris.length * 9), col = new Float32Array(tris.length * 9), idx = new Uint32Array(tris.length * 3);
  tris.forEach(([a, b, c, rgb], t) => {
    [a, b, c].forEach((v, k) => {
      p.set(positions.subarray(3 * v, 3 * v + 3), 9 * t + 3 * k);
      col.set(rgb, 9 * t + 3 * k);
      idx[3 * t + k] = 3 * t + k;
    });
  });
  return { positions: p, indices: idx, colors: col };
}

async function meshPage(id) {
  const g = generation;
  const m = await api.getJson("/v1/meshes/" + id);
  const info = h("div", { class: "panel" }, h("dl", { class: "stats" },
    h("dt", {}, "vertices / faces"), h("dd", {}, m.vertices + " / " + m.faces),
    h("dt", {}, "boundary loops"), h("dd", {}, (m.boundary_loops || []).map((l) => l.vertices + " vertices, " + fmt(l.length, 1) + " mm").join("; ") || "none"),
    h("dt", {}, "problems"), h("dd", {}, problemsOf(m)),
    h("dt", {}, "area"), h("dd", {}, fmt(m.area, 0) + " mm²"),
    h("dt", {}, "sha256"), h("dd", {}, h("code", {}, m.sha256))));
  const rawBox = h("div", {});
  const jobBox = h("div", {});
  const preprocess = h("button", { type: "button", id: "preprocess" }, "Preprocess");
  const surfBox = h("div", { id: "surface" });
  main.replaceChildren(h("h2", {}, "Mesh " + (m.name || short(m.id))), h("div", { class: "row" }, rawBox, info), h("p", {}, preprocess, jobBox), surfBox);
  const raw = viewerIn(rawBox);
  raw.setLayer("mesh", await meshJson("/v1/meshes/" + id + "/file?format=json"));
  raw.frame();
  preprocess.addEventListener("click", guarded(async () => {
    const job = await api.postJson("/v1/meshes/" + id + "/preprocess", {});
    jobBox.replaceChildren(jobBar(job, (j) => j.state === "succeeded" && g === generation && showSurfaces()));
  }));
  const showSurfaces = guarded(async () => {
    const list = await api.getJson("/v1/surfaces?mesh_id=" + id + "&limit=10");
    if (g !== generation) return;
    if (!list.items.length) {
      surfBox.replaceChildren(h("p", { class: "muted" }, "Not preprocessed yet: press Preprocess, or train a model with this mesh."));
      return;
    }
    await surfacePanel(list.items[0], surfBox, id, g);
  });
  await showSurfaces();
}

/** The stage table, a before/after comparison of two stages and the checkerboard. */
async function surfacePanel(s, box, meshId, g) {
  const stages = h("table", {}, h("thead", {}, h("tr", {}, ["stage", "vertices", "faces", "seconds"].map((t) => h("th", {}, t)))),
    h("tbody", {}, s.stages.map((st) => h("tr", {}, h("td", {}, st.name), h("td", { class: "num" }, st.vertices), h("td", { class: "num" }, st.faces), h("td", { class: "num" }, fmt(st.seconds, 3))))));
  const quality = h("dl", { class: "stats" },
    h("dt", {}, "fit RMS / max"), h("dd", {}, fmt(s.fit_rms_mm, 3) + " / " + fmt(s.fit_max_mm, 3) + " mm"),
    h("dt", {}, "stretch"), h("dd", {}, fmt(s.stretch, 3)),
    h("dt", {}, "flipped triangles"), h("dd", {}, s.flipped_triangles),
    h("dt", {}, "control points / degree"), h("dd", {}, s.control_points.join(" x ") + " / " + s.degree.join(", ")));
  const choices = ["raw", ...s.stage_meshes.filter((n) => n !== "parametrization")];
  const pick = (idName, dflt) => h("select", { id: idName }, choices.map((c) => h("option", { value: c, selected: c === dflt }, c)));
  const after = choices.includes("trimmed") ? "trimmed" : choices[choices.length - 1];
  const beforeSel = pick("stage-before", "raw"), afterSel = pick("stage-after", after);
  const left = h("div", {}), right = h("div", {});
  const camera = new Camera();
  const checkBox = h("div", {});
  box.replaceChildren(
    h("h3", {}, "Preprocessing of surface " + short(s.id)), h("div", { class: "row" }, h("div", { class: "panel" }, stages), h("div", { class: "panel" }, quality)),
    h("h3", {}, "Before and after"), h("p", { class: "inline" }, "before ", beforeSel, " after ", afterSel, h("span", { class: "muted" }, "  (drag to orbit, right-drag to pan, wheel to zoom; both views move together)")),
    h("div", { class: "row", id: "stage-compare" }, left, right),
    h("h3", {}, "Parametrization"), h("p", { class: "muted" }, "The regular (u, v) grid sampled from the parametrization, drawn as a 10 x 10 checkerboard: even squares mean low stretch."), checkBox);
  const vb = viewerIn(left, camera), va = viewerIn(right, camera);
  const load = async (viewer, stage) => {
    const path = stage === "raw" ? "/v1/meshes/" + meshId + "/file?format=json" : "/v1/surfaces/" + s.id + "/file?format=json&stage=" + stage;
    viewer.setLayer("mesh", await meshJson(path));
  };
  const compare = guarded(async () => {
    await Promise.all([load(vb, beforeSel.value), load(va, afterSel.value)]);
    if (g !== generation) return;
    // Aligned stages live in the reference's frame: frame the camera on the later view.
    va.frame();
    main.dataset.stagesShown = beforeSel.value + ">" + afterSel.value;
  });
  beforeSel.addEventListener("change", compare);
  afterSel.addEventListener("change", compare);
  await compare();
  const gridStage = s.stage_meshes.includes("sampled") ? "sampled" : "fitted";
  const grid = await meshJson("/v1/surfaces/" + s.id + "/file?format=json&stage=" + gridStage);
  const [nu, nv] = s.grid;
  if (grid.positions.length / 3 === nu * nv) {
    const cv = viewerIn(checkBox);
    cv.setLayer("checker", checkerboard(grid.positions, nu, nv));
    cv.frame();
  } else {
    checkBox.replaceChildren(h("p", { class: "problem" }, "The " + gridStage + " stage is not a " + nu + " x " + nv + " grid."));
  }
}

// ---------- jobs page ----------

async function jobsPage() {
  const list = await api.getJson("/v1/jobs?limit=50");
  main.replaceChildren(h("h2", {}, "Jobs"),
    list.items.length ? h("div", { id: "job-list" }, list.items.map((j) => h("div", { class: "panel" }, jobBar(j), h("span", { class: "muted" }, " created " + when(j.created_at) + resultLink(j)))))
      : h("p", { class: "muted" }, "No jobs yet."));
}

function resultLink(j) {
  const r = j.result || {};
  if (r.model_id) return " · model " + short(r.model_id);
  if (r.fit_id) return " · fit " + short(r.fit_id);
  if (r.surface_id) return " · surface " + short(r.surface_id);
  return "";
}

// ---------- models ----------

async function modelsPage() {
  const [models, meshes] = await Promise.all([api.getJson("/v1/models?limit=100"), api.getJson("/v1/meshes?limit=200")]);
  const rows = models.items.map((m) => h("tr", { class: "clickable", "data-model-id": m.id, onclick: () => (location.hash = "#/models/" + m.id) },
    h("td", {}, m.name), h("td", { class: m.status === "failed" ? "problem" : "" }, m.status), h("td", { class: "num" }, m.n_shapes),
    h("td", {}, m.grid ? m.grid.join(" x ") : "-"), h("td", { class: "num" }, m.eigenvalues ? m.eigenvalues.length : "-"),
    h("td", {}, m.description_length ? fmt(m.description_length.initial, 3) + " → " + fmt(m.description_length.final, 3) : "-"), h("td", {}, when(m.created_at))));
  const boxes = meshes.items.map((m) => h("label", { class: "mesh-choice" }, h("input", { type: "checkbox", value: m.id, checked: true }), " " + (m.name || short(m.id)) + " "));
  const jobBox = h("div", { id: "train-job" });
  const form = h("form", { id: "train-form", class: "panel" },
    h("h3", {}, "Train a model"), h("div", {}, boxes.length ? boxes : h("span", { class: "muted" }, "Upload at least three meshes first.")),
    h("p", { class: "inline" },
      h("label", {}, "name ", h("input", { name: "name", value: "model " + new Date().toISOString().slice(0, 16), size: 24 })),
      h("label", {}, " correspondence ", h("select", { name: "method" }, h("option", { value: "mdl" }, "mdl (optimized)"), h("option", { value: "none" }, "none (identity)"))),
      h("label", {}, " landmarks per side ", h("input", { name: "landmarks", type: "number", value: 51, min: 5, max: 201, size: 4 })),
      h("button", { type: "submit" }, "Train")),
    jobBox);
  form.addEventListener("submit", guarded(async (e) => {
    e.preventDefault();
    const ids = boxes.map((b) => b.querySelector("input")).filter((i) => i.checked).map((i) => i.value);
    const fd = new FormData(form);
    const res = await api.postJson("/v1/models", {
      name: fd.get("name"), mesh_ids: ids,
      correspondence: { method: fd.get("method"), landmarks: Number(fd.get("landmarks")) },
    });
    jobBox.replaceChildren(jobBar(res.job, (j) => {
      if (j.state === "succeeded") jobBox.appendChild(h("p", {}, h("a", { href: "#/models/" + res.model.id, id: "open-model" }, "Open the model")));
    }));
  }));
  main.replaceChildren(h("h2", {}, "Models"),
    h("table", { id: "model-table" }, h("thead", {}, h("tr", {}, ["name", "status", "shapes", "grid", "modes", "DL initial → final", "created"].map((t) => h("th", {}, t)))), h("tbody", {}, rows)),
    form);
}

/** The native model file (SPEC 1.4) parsed: mean, modes, eigenvalues, faces as typed arrays. */
function parseNative(buf) {
  const magic = new TextDecoder().decode(new Uint8Array(buf, 0, 8));
  if (magic !== "AORTASSM") throw new Error("the export is not a native model file");
  const dv = new DataView(buf);
  const hlen = dv.getUint32(12, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 16, hlen)));
  const arr = (name) => header.arrays.find((a) => a.name === name);
  const f8 = (name) => {
    const a = arr(name);
    return new Float64Array(buf, a.offset, a.shape.reduce((x, y) => x * y, 1));
  };
  const fa = arr("faces");
  const nf = fa.shape[0] * 3;
  const faces = new Uint32Array(nf);
  for (let i = 0; i < nf; i++) faces[i] = Number(dv.getBigUint64(fa.offset + 8 * i, true));
  return { header, mean: f8("mean"), modes: f8("modes"), eigenvalues: f8("eigenvalues"), faces, nModes: header.n_modes, nPoints: header.n_landmarks };
}

async function modelPage(id) {
  const g = generation;
  const m = await api.getJson("/v1/models/" + id);
  const head = h("div", { class: "panel" }, h("dl", { class: "stats" },
    h("dt", {}, "status"), h("dd", { id: "model-status" }, m.status),
    h("dt", {}, "shapes"), h("dd", {}, m.n_shapes),
    h("dt", {}, "grid"), h("dd", {}, m.grid ? m.grid.join(" x ") : "-"),
    h("dt", {}, "description length"), h("dd", {}, m.description_length ? fmt(m.description_length.initial, 4) + " → " + fmt(m.description_length.final, 4) + " in " + m.description_length.iterations + " iterations" : "-"),
    h("dt", {}, "smallest Jacobian"), h("dd", {}, m.min_jacobian ? fmt(Math.min(...m.min_jacobian), 3) : "-")));
  main.replaceChildren(h("h2", {}, "Model " + m.name), head);
  if (m.status !== "ready") {
    if (m.status === "failed") main.appendChild(h("p", { class: "problem" }, m.error || "training failed"));
    const job = await api.getJson("/v1/jobs/" + m.job_id);
    main.appendChild(jobBar(job, (j) => j.state === "succeeded" && g === generation && route()));
    return;
  }
  const model = parseNative(await api.getBuffer("/v1/models/" + id + "/export?format=native"));
  if (g !== generation) return;
  const np = model.nPoints, nm = model.nModes;
  const sd = new Float64Array(nm);
  const positions = new Float32Array(np * 3);
  const viewBox = h("div", {});
  const colourSel = h("select", { id: "colour-by" }, h("option", { value: "current" }, "displacement from the mean"),
    [...Array(nm).keys()].map((k) => h("option", { value: String(k) }, "mode " + (k + 1) + " magnitude (per sd)")), h("option", { value: "none" }, "no colour"));
  const legend = h("div", { class: "legend" }, "0", h("div", { class: "bar" }), h("span", { id: "colour-max" }, ""));
  const sliders = h("div", { class: "sliders panel" }, h("h3", {}, "Modes (-3 to +3 sd)"),
    [...Array(nm).keys()].map((k) => {
      const out = h("span", { class: "num" }, "0.0");
      const input = h("input", { type: "range", min: -3, max: 3, step: 0.1, value: 0, id: "mode-" + k, "aria-label": "mode " + (k + 1) });
      input.addEventListener("input", () => {
        sd[k] = Number(input.value);
        out.textContent = sd[k].toFixed(1);
        deform();
      });
      return h("div", { class: "slider" }, h("label", { for: "mode-" + k }, "mode " + (k + 1)), input, out);
    }),
    h("p", {}, h("button", { type: "button", onclick: () => setSliders(new Array(nm).fill(0)) }, "Reset")),
    h("p", {}, "colour ", colourSel), legend,
    h("p", { class: "muted" }, "Explained variance: " + (m.explained_variance || []).map((v) => (100 * v).toFixed(1) + " %").join(", ")));
  main.appendChild(h("div", { class: "row" }, viewBox, sliders));
  const viewer = viewerIn(viewBox, undefined, "view wide");
  viewer.canvas.id = "model-canvas";
  const magnitude = (k) => {
    const out = new Float64Array(np);
    const s = Math.sqrt(Math.max(0, model.eigenvalues[k]));
    for (let i = 0; i < np; i++) {
      const o = (k * np + i) * 3;
      out[i] = s * Math.hypot(model.modes[o], model.modes[o + 1], model.modes[o + 2]);
    }
    return out;
  };
  function deform() {
    const disp = new Float64Array(np);
    for (let i = 0; i < np * 3; i++) positions[i] = model.mean[i];
    for (let k = 0; k < nm; k++) {
      if (!sd[k]) continue;
      const s = sd[k] * Math.sqrt(Math.max(0, model.eigenvalues[k]));
      const base = k * np * 3;
      for (let i = 0; i < np * 3; i++) positions[i] += s * model.modes[base + i];
    }
    for (let i = 0; i < np; i++) disp[i] = Math.hypot(positions[3 * i] - model.mean[3 * i], positions[3 * i + 1] - model.mean[3 * i + 1], positions[3 * i + 2] - model.mean[3 * i + 2]);
    let values = null;
    if (colourSel.value === "current") values = disp;
    else if (colourSel.value !== "none") values = magnitude(Number(colourSel.value));
    const max = values ? Math.max(1e-9, ...values) : 0;
    document.getElementById("colour-max").textContent = values ? fmt(max, 2) + " mm" : "";
    const colors = values && max > 1e-9 ? colorsOf(values, max) : uniformColors(np, [0.82, 0.79, 0.74]);
    if (!viewer.layers.has("shape")) viewer.setLayer("shape", { positions, indices: model.faces, colors });
    else {
      viewer.setPositions("shape", positions);
      viewer.setColors("shape", colors);
    }
    main.dataset.deformed = String(Array.from(sd).some((v) => v !== 0));
  }
  function setSliders(values) {
    values.forEach((v, k) => {
      if (k >= nm) return;
      sd[k] = v;
      const input = document.getElementById("mode-" + k);
      input.value = Math.max(-3, Math.min(3, v));
      input.nextSibling.textContent = v.toFixed(1);
    });
    deform();
  }
  colourSel.addEventListener("change", deform);
  deform();
  viewer.frame();

  // Charts rendered by the server, fetched with the key and shown as blob images.
  const charts = h("div", { class: "row", id: "charts" });
  main.appendChild(h("h3", {}, "Quality"));
  main.appendChild(charts);
  for (const c of ["variance", "dl", "generalization", "specificity", "compactness"]) {
    const img = h("img", { class: "chart", alt: c + " chart", "data-chart": c });
    charts.appendChild(img);
    api.objectUrl("/v1/models/" + id + "/charts/" + c + "?format=svg").then((u) => (img.src = u)).catch((e) => img.replaceWith(h("p", { class: "problem" }, c + ": " + problemText(e))));
  }

  // Scores of the training shapes in two chosen modes.
  const scores = await api.getJson("/v1/models/" + id + "/scores");
  if (g !== generation) return;
  const modeSel = (idName, dflt) => h("select", { id: idName }, [...Array(nm).keys()].map((k) => h("option", { value: k, selected: k === dflt }, "mode " + (k + 1))));
  const xs = modeSel("score-x", 0), ys = modeSel("score-y", Math.min(1, nm - 1));
  const plot = h("div", {});
  const drawScores = () => {
    const pts = scores.scores.map((row, i) => ({ x: row[Number(xs.value)] || 0, y: row[Number(ys.value)] || 0, label: short(scores.mesh_ids[i]) }));
    plot.replaceChildren(scatter(pts, "mode " + (Number(xs.value) + 1) + " (sd)", "mode " + (Number(ys.value) + 1) + " (sd)"));
  };
  xs.addEventListener("change", drawScores);
  ys.addEventListener("change", drawScores);
  drawScores();

  // Sampling with a seed, shown on the sliders and downloadable.
  const seed = h("input", { type: "number", id: "seed", value: 1, min: 0, size: 6 });
  const fmtSel = h("select", {}, ["stl", "ply", "obj", "vtk"].map((f) => h("option", { value: f }, f)));
  const sampleBody = () => ({ count: 1, seed: Number(seed.value) });
  const sample = h("div", { class: "panel" }, h("h3", {}, "Sample"),
    h("p", { class: "inline" }, "seed ", seed,
      h("button", { type: "button", id: "sample", onclick: guarded(async () => {
        const res = await api.postJson("/v1/models/" + id + "/samples?format=json", sampleBody());
        setSliders(res.samples[0].coefficients);
      }) }, "Draw"),
      fmtSel,
      h("button", { type: "button", onclick: guarded(() => api.download("POST", "/v1/models/" + id + "/samples?format=" + fmtSel.value, "sample-" + seed.value + "." + fmtSel.value, sampleBody())) }, "Download")),
    h("p", { class: "muted" }, "A seeded normal draw of every mode's coefficient; the sliders show it (clipped to ±3 sd)."),
    h("h3", {}, "Downloads"),
    h("p", {},
      h("button", { type: "button", onclick: guarded(() => api.download("GET", "/v1/models/" + id + "/mean?format=stl", "mean.stl")) }, "mean (STL)"), " ",
      h("button", { type: "button", onclick: guarded(() => api.download("GET", "/v1/models/" + id + "/export?format=native", id + ".aortassm")) }, "model file"), " ",
      h("button", { type: "button", onclick: guarded(() => api.download("GET", "/v1/models/" + id + "/modes/0/picture?sd=3&format=png", "mode1.png")) }, "mode 1 picture (PNG)")));
  main.appendChild(h("div", { class: "row" }, h("div", { class: "panel" }, h("h3", {}, "Scores"), h("p", {}, xs, " against ", ys), plot), sample, await fitForm(id, g)));
}

/** Fit a stored scan to model `id`. */
async function fitForm(id, g) {
  const meshes = await api.getJson("/v1/meshes?limit=200");
  const sel = h("select", { id: "fit-mesh" }, meshes.items.map((m) => h("option", { value: m.id }, m.name || short(m.id))));
  const jobBox = h("div", { id: "fit-job" });
  const go = h("button", { type: "button", id: "fit-start" }, "Fit");
  go.addEventListener("click", guarded(async () => {
    const job = await api.postJson("/v1/models/" + id + "/fit", { mesh_id: sel.value });
    jobBox.replaceChildren(jobBar(job, (j) => {
      if (j.state === "succeeded" && j.result && j.result.fit_id && g === generation) jobBox.appendChild(h("p", {}, h("a", { href: "#/fits/" + j.result.fit_id, id: "open-fit" }, "Open the fit")));
    }));
  }));
  return h("div", { class: "panel" }, h("h3", {}, "Fit a scan"), h("p", {}, sel, " ", go), jobBox);
}

// ---------- fits ----------

async function fitsPage() {
  const list = await api.getJson("/v1/fits?limit=100");
  const rows = list.items.map((f) => h("tr", { class: "clickable", "data-fit-id": f.id, onclick: () => (location.hash = "#/fits/" + f.id) },
    h("td", {}, short(f.id)), h("td", {}, short(f.model_id)), h("td", {}, short(f.mesh_id)), h("td", { class: "num" }, fmt(f.rms_mm, 3)), h("td", { class: "num" }, fmt(f.p95_mm, 3)), h("td", { class: "num" }, fmt(100 * f.within_1mm, 1)), h("td", {}, when(f.created_at))));
  main.replaceChildren(h("h2", {}, "Fits"), rows.length ? h("table", {}, h("thead", {}, h("tr", {}, ["fit", "model", "scan", "RMS (mm)", "p95 (mm)", "within 1 mm (%)", "created"].map((t) => h("th", {}, t)))), h("tbody", {}, rows)) : h("p", { class: "muted" }, "No fits yet: open a model and fit a scan."));
}

/** For every point of `query`, the distance to the nearest point of the triangle mesh `target`. */
function surfaceDistances(query, target) {
  const tp = target.positions, ti = target.indices;
  let lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < tp.length; i += 3) for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], tp[i + k]); hi[k] = Math.max(hi[k], tp[i + k]); }
  const nT = ti.length / 3;
  const size = Math.max(1e-6, Math.cbrt(((hi[0] - lo[0] + 1e-6) * (hi[1] - lo[1] + 1e-6) * (hi[2] - lo[2] + 1e-6)) / Math.max(1, nT / 2)));
  const dims = [0, 1, 2].map((k) => Math.max(1, Math.ceil((hi[k] - lo[k]) / size) + 1));
  const cells = new Map();
  const key = (a, b, c) => (a * dims[1] + b) * dims[2] + c;
  const cellOf = (v, k) => Math.min(dims[k] - 1, Math.max(0, Math.floor((v - lo[k]) / size)));
  for (let t = 0; t < nT; t++) {
    const bmin = [Infinity, Infinity, Infinity], bmax = [-Infinity, -Infinity, -Infinity];
    for (let c = 0; c < 3; c++) for (let k = 0; k < 3; k++) { const v = tp[3 * ti[3 * t + c] + k]; bmin[k] = Math.min(bmin[k], v); bmax[k] = Math.max(bmax[k], v); }
    for (let a = cellOf(bmin[0], 0); a <= cellOf(bmax[0], 0); a++)
      for (let b = cellOf(bmin[1], 1); b <= cellOf(bmax[1], 1); b++)
        for (let c = cellOf(bmin[2], 2); c <= cellOf(bmax[2], 2); c++) {
          const kk = key(a, b, c);
          if (!cells.has(kk)) cells.set(kk, []);
          cells.get(kk).push(t);
        }
  }
  const out = new Float64Array(query.length / 3);
  const stamp = new Int32Array(nT).fill(-1);
  for (let q = 0; q < out.length; q++) {
    const p = [query[3 * q], query[3 * q + 1], query[3 * q + 2]];
    const c0 = [0, 1, 2].map((k) => Math.floor((p[k] - lo[k]) / size));
    let best = Infinity;
    // Past this ring every cell of the grid has been searched.
    const rAll = Math.max(...[0, 1, 2].map((k) => Math.max(Math.abs(c0[k]), Math.abs(dims[k] - 1 - c0[k]))));
    for (let r = 0; ; r++) {
      // Every triangle within r cells has been seen; stop when the next ring is farther.
      for (let a = c0[0] - r; a <= c0[0] + r; a++) for (let b = c0[1] - r; b <= c0[1] + r; b++) for (let c = c0[2] - r; c <= c0[2] + r; c++) {
        if (Math.max(Math.abs(a - c0[0]), Math.abs(b - c0[1]), Math.abs(c - c0[2])) !== r) continue;
        if (a < 0 || b < 0 || c < 0 || a >= dims[0] || b >= dims[1] || c >= dims[2]) continue;
        const list = cells.get(key(a, b, c));
        if (!list) continue;
        for (const t of list) {
          if (stamp[t] === q) continue;
          stamp[t] = q;
          best = Math.min(best, pointTriangle(p, tp, ti[3 * t], ti[3 * t + 1], ti[3 * t + 2]));
        }
      }
      if (best <= r * size || r >= rAll) break;
    }
    out[q] = best;
  }
  return out;
}

/** Distance from p to triangle (a, b, c) of `P` (closest point by the Voronoi regions). */
function pointTriangle(p, P, ia, ib, ic) {
  const a = [P[3 * ia], P[3 * ia + 1], P[3 * ia + 2]], b = [P[3 * ib], P[3 * ib + 1], P[3 * ib + 2]], c = [P[3 * ic], P[3 * ic + 1], P[3 * ic + 2]];
  const sub = (x, y) => [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
  const dot = (x, y) => x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
  const ab = sub(b, a), ac = sub(c, a), ap = sub(p, a);
  const d1 = dot(ab, ap), d2 = dot(ac, ap);
  const dist = (q) => Math.hypot(p[0] - q[0], p[1] - q[1], p[2] - q[2]);
  const at = (s, t) => [a[0] + s * ab[0] + t * ac[0], a[1] + s * ab[1] + t * ac[1], a[2] + s * ab[2] + t * ac[2]];
  if (d1 <= 0 && d2 <= 0) return dist(a);
  const bp = sub(p, b), d3 = dot(ab, bp), d4 = dot(ac, bp);
  if (d3 >= 0 && d4 <= d3) return dist(b);
  const vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return dist(at(d1 / (d1 - d3), 0));
  const cp = sub(p, c), d5 = dot(ab, cp), d6 = dot(ac, cp);
  if (d6 >= 0 && d5 <= d6) return dist(c);
  const vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return dist(at(0, d2 / (d2 - d6)));
  const va = d3 * d6 - d5 * d4;
  if (va <= 0 && d4 - d3 >= 0 && d5 - d6 >= 0) {
    const w = (d4 - d3) / (d4 - d3 + (d5 - d6));
    return dist([b[0] + w * (c[0] - b[0]), b[1] + w * (c[1] - b[1]), b[2] + w * (c[2] - b[2])]);
  }
  const denom = 1 / (va + vb + vc);
  return dist(at(vb * denom, vc * denom));
}

async function fitPage(id) {
  const g = generation;
  const f = await api.getJson("/v1/fits/" + id);
  const [fit, scan] = await Promise.all([meshJson("/v1/fits/" + id + "/file?format=json"), meshJson("/v1/meshes/" + f.mesh_id + "/file?format=json")]);
  if (g !== generation) return;
  const dFit = surfaceDistances(fit.positions, scan);
  const dScan = surfaceDistances(scan.positions, fit);
  const cap = Math.max(1, f.p95_mm * 2, (f.scan_to_fit && f.scan_to_fit.p95) || 0);
  const stat = (d) => d ? [fmt(d.rms, 3), fmt(d.p95, 3), fmt(d.max, 3), fmt(d.mean, 3), fmt(100 * d.within_1mm, 1), d.n_points] : [];
  const statRow = (name, d) => h("tr", {}, h("td", {}, name), stat(d).map((v) => h("td", { class: "num" }, v)));
  const stats = h("table", { id: "fit-stats" }, h("thead", {}, h("tr", {}, ["distance (mm)", "RMS", "p95", "max", "mean", "within 1 mm (%)", "points"].map((t) => h("th", {}, t)))),
    h("tbody", {}, statRow("fit → scan", f.fit_to_scan), statRow("scan → fit", f.scan_to_fit),
      f.coverage && f.coverage.covered_scan_to_fit ? statRow("scan → fit, covered part", f.coverage.covered_scan_to_fit) : null));
  const more = h("dl", { class: "stats" },
    h("dt", {}, "model"), h("dd", {}, h("a", { href: "#/models/" + f.model_id }, short(f.model_id))),
    h("dt", {}, "scan"), h("dd", {}, h("a", { href: "#/meshes/" + f.mesh_id }, short(f.mesh_id))),
    h("dt", {}, "iterations"), h("dd", {}, f.iterations + (f.converged ? " (converged)" : " (not converged)")),
    h("dt", {}, "pose scale"), h("dd", {}, fmt(f.pose.scale, 4)),
    h("dt", {}, "refined"), h("dd", {}, f.refined ? "yes, moved " + fmt(f.refinement_rms_mm, 3) + " mm RMS" : "no"),
    f.coverage && Number.isFinite(f.coverage.area_within_2mm) ? [h("dt", {}, "scan area within 2 mm"), h("dd", {}, fmt(100 * f.coverage.area_within_2mm, 1) + " %")] : null,
    h("dt", {}, "seconds"), h("dd", {}, fmt(f.seconds, 2)));
  const camera = new Camera();
  const left = h("div", {}, h("p", { class: "muted" }, "fitted surface coloured by its distance to the scan (scan translucent)"));
  const right = h("div", {}, h("p", { class: "muted" }, "scan coloured by its distance to the fitted surface"));
  const fileBtn = (label, fmtName, name) => h("button", { type: "button", onclick: guarded(() => api.download("GET", "/v1/fits/" + id + "/file?format=" + fmtName, name)) }, label);
  main.replaceChildren(h("h2", {}, "Fit " + short(id)),
    h("div", { class: "row", id: "fit-views" }, left, right),
    h("div", { class: "legend" }, "0 mm", h("div", { class: "bar" }), fmt(cap, 2) + " mm and beyond"),
    h("div", { class: "row" }, h("div", { class: "panel" }, h("h3", {}, "Distances"), stats, more),
      h("div", { class: "panel" }, h("h3", {}, "Mode coefficients (sd)"), signedBars(f.coefficients, f.coefficients.map((_, k) => "mode " + (k + 1)))),
      h("div", { class: "panel" }, h("h3", {}, "Downloads"), h("p", {}, fileBtn("surface (STL)", "stl", "fit-" + id + ".stl"), " ", fileBtn("surface (PLY)", "ply", "fit-" + id + ".ply"), " ", fileBtn("FE shell (Abaqus .inp)", "inp", "fit-" + id + ".inp"), " ", fileBtn("FE shell (VTK)", "vtk-shell", "fit-" + id + "-shell.vtk")))));
  const vl = viewerIn(left, camera), vr = viewerIn(right, camera);
  vl.canvas.id = "fit-canvas";
  vl.setLayer("fit", { positions: fit.positions, indices: fit.indices, colors: colorsOf(dFit, cap) });
  vl.setLayer("scan", { positions: scan.positions, indices: scan.indices, alpha: 0.35 });
  vr.setLayer("scan", { positions: scan.positions, indices: scan.indices, colors: colorsOf(dScan, cap) });
  vl.frame();
  main.dataset.fitShown = id;
}

// ---------- routing ----------

const routes = [
  [/^#\/meshes\/([0-9a-f-]+)$/, meshPage, "meshes"],
  [/^#\/jobs$/, jobsPage, "jobs"],
  [/^#\/models$/, modelsPage, "models"],
  [/^#\/models\/([0-9a-f-]+)$/, modelPage, "models"],
  [/^#\/fits$/, fitsPage, "fits"],
  [/^#\/fits\/([0-9a-f-]+)$/, fitPage, "fits"],
  [/^(#\/meshes)?$/, meshesPage, "meshes"],
];

async function route() {
  generation += 1;
  aborter.abort();
  aborter = new AbortController();
  clearError();
  const hash = location.hash === "#" ? "" : location.hash;
  const found = routes.find(([re]) => re.test(hash)) || routes[routes.length - 1];
  const [re, page, nav] = found;
  document.querySelectorAll("nav a").forEach((a) => a.classList.toggle("active", a.dataset.nav === nav));
  const args = (hash.match(re) || []).slice(1).filter((a) => a && !a.startsWith("#"));
  main.replaceChildren(h("p", { class: "muted" }, "Loading…"));
  delete main.dataset.ready;
  delete main.dataset.route;
  try {
    await page(...args);
  } catch (e) {
    if (e && e.name === "AbortError") return;
    showError(e);
    main.replaceChildren();
  }
  main.dataset.route = hash;
  main.dataset.ready = String(generation);
}

window.addEventListener("hashchange", route);
route();
