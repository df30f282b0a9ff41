// A small WebGL viewer for triangle meshes: per-vertex colours, two-sided head-light shading,
// orbit (left drag), pan (right or shift drag), zoom (wheel), and cameras shared between
// viewers for side-by-side comparisons. Written by hand: the page needs only this much of a 3D
// library, and it stays a few kilobytes in the binary.

const VS = `
attribute vec3 aPos; attribute vec3 aNormal; attribute vec3 aColor;
uniform mat4 uView; uniform mat4 uProj;
varying vec3 vNormal; varying vec3 vColor;
void main() {
  vec4 p = uView * vec4(aPos, 1.0);
  vNormal = mat3(uView) * aNormal;
  vColor = aColor;
  gl_Position = uProj * p;
}`;

const FS = `
precision mediump float;
varying vec3 vNormal; varying vec3 vColor;
uniform float uAlpha;
void main() {
  float l = abs(normalize(vNormal).z);
  gl_FragColor = vec4(vColor * (0.28 + 0.72 * l), uAlpha);
}`;

function normalize3(v) {
  const n = Math.hypot(v[0], v[1], v[2]) || 1;
  return [v[0] / n, v[1] / n, v[2] / n];
}
function cross(a, b) {
  return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
}

/** Per-vertex normals (area-weighted face normals) of `positions` (n*3) and `indices`. */
export function vertexNormals(positions, indices) {
  const n = new Float32Array(positions.length);
  for (let f = 0; f < indices.length; f += 3) {
    const a = indices[f] * 3, b = indices[f + 1] * 3, c = indices[f + 2] * 3;
    const ux = positions[b] - positions[a], uy = positions[b + 1] - positions[a + 1], uz = positions[b + 2] - positions[a + 2];
    const vx = positions[c] - positions[a], vy = positions[c + 1] - positions[a + 1], vz = positions[c + 2] - positions[a + 2];
    const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
    for (const i of [a, b, c]) {
      n[i] += nx; n[i + 1] += ny; n[i + 2] += nz;
    }
  }
  for (let i = 0; i < n.length; i += 3) {
    const l = Math.hypot(n[i], n[i + 1], n[i + 2]) || 1;
    n[i] /= l; n[i + 1] /= l; n[i + 2] /= l;
  }
  return n;
}

/** A sequential colour map (dark blue, teal, green, yellow) for t in 0..1, as [r, g, b] 0..1. */
export function colormap(t) {
  const stops = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  t = Math.min(1, Math.max(0, Number.isFinite(t) ? t : 0)) * 4;
  const i = Math.min(3, Math.floor(t));
  const f = t - i;
  return [0, 1, 2].map((k) => (stops[i][k] + (stops[i + 1][k] - stops[i][k]) * f) / 255);
}

/** Colours (n*3) of `values` through `colormap`, scaled by `max`. */
export function colorsOf(values, max) {
  const c = new Float32Array(values.length * 3);
  const m = max > 0 ? max : 1;
  for (let i = 0; i < values.length; i++) {
    const [r, g, b] = colormap(values[i] / m);
    c[3 * i] = r; c[3 * i + 1] = g; c[3 * i + 2] = b;
  }
  return c;
}

/** One colour for every vertex. */
export function uniformColors(n, rgb) {
  const c = new Float32Array(n * 3);
  for (let i = 0; i < n; i++) c.set(rgb, 3 * i);
  return c;
}

/** A camera: orbit angles about a target, distance; shared by linked viewers. */
export class Camera {
  constructor() {
    this.target = [0, 0, 0];
    this.distance = 100;
    this.yaw = 0.6;
    this.pitch = 0.25;
    this.radius = 50;
    this.viewers = new Set();
  }
  changed() {
    this.viewers.forEach((v) => v.draw());
  }
  eye() {
    const cp = Math.cos(this.pitch);
    const d = [cp * Math.sin(this.yaw), Math.sin(this.pitch), cp * Math.cos(this.yaw)];
    return [this.target[0] + this.distance * d[0], this.target[1] + this.distance * d[1], this.target[2] + this.distance * d[2]];
  }
  /** Column-major view matrix. */
  view() {
    const e = this.eye();
    const f = normalize3([this.target[0] - e[0], this.target[1] - e[1], this.target[2] - e[2]]);
    const r = normalize3(cross(f, [0, 1, 0]));
    const u = cross(r, f);
    const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    return new Float32Array([
      r[0], u[0], -f[0], 0,
      r[1], u[1], -f[1], 0,
      r[2], u[2], -f[2], 0,
      -dot(r, e), -dot(u, e), dot(f, e), 1,
    ]);
  }
  /** Screen-right and screen-up axes in world space (for panning). */
  axes() {
    const e = this.eye();
    const f = normalize3([this.target[0] - e[0], this.target[1] - e[1], this.target[2] - e[2]]);
    const r = normalize3(cross(f, [0, 1, 0]));
    return [r, cross(r, f)];
  }
}

export class Viewer {
  constructor(canvas, camera) {
    this.canvas = canvas;
    const gl = canvas.getContext("webgl", { preserveDrawingBuffer: true, antialias: true });
    if (!gl) throw new Error("this browser has no WebGL");
    this.gl = gl;
    this.uintIndices = !!gl.getExtension("OES_element_index_uint");
    this.layers = new Map();
    this.camera = camera || new Camera();
    this.camera.viewers.add(this);
    this.program = this.compile();
    this.bindMouse();
    this.resizeObserver = new ResizeObserver(() => this.draw());
    this.resizeObserver.observe(canvas);
  }

  compile() {
    const gl = this.gl;
    const shader = (type, src) => {
      const s = gl.createShader(type);
      gl.shaderSource(s, src);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      return s;
    };
    const p = gl.createProgram();
    gl.attachShader(p, shader(gl.VERTEX_SHADER, VS));
    gl.attachShader(p, shader(gl.FRAGMENT_SHADER, FS));
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
    return p;
  }

  /**
   * Sets (or replaces) layer `name`: positions (n*3), indices (faces*3), colours (n*3, 0..1)
   * and opacity. Layers with opacity below 1 are drawn last, without depth writes.
   */
  setLayer(name, { positions, indices, colors, alpha = 1 }) {
    const gl = this.gl;
    const old = this.layers.get(name);
    const layer = old || { pos: gl.createBuffer(), nrm: gl.createBuffer(), col: gl.createBuffer(), idx: gl.createBuffer() };
    layer.positions = positions instanceof Float32Array ? positions : new Float32Array(positions);
    layer.alpha = alpha;
    let idx = indices instanceof Uint32Array ? indices : new Uint32Array(indices);
    if (!this.uintIndices) {
      if (layer.positions.length / 3 > 65535) throw new Error("mesh too large for this WebGL");
      idx = new Uint16Array(idx);
    }
    layer.count = idx.length;
    layer.indexType = idx instanceof Uint32Array ? gl.UNSIGNED_INT : gl.UNSIGNED_SHORT;
    layer.indices = idx;
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, layer.idx);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, idx, gl.STATIC_DRAW);
    this.layers.set(name, layer);
    this.setPositions(name, layer.positions);
    this.setColors(name, colors || uniformColors(layer.positions.length / 3, [0.82, 0.79, 0.74]));
  }

  removeLayer(name) {
    this.layers.delete(name);
    this.draw();
  }

  /** New vertex positions for a layer (same count), e.g. a mode slider's deformation. */
  setPositions(name, positions) {
    const gl = this.gl;
    const layer = this.layers.get(name);
    layer.positions = positions;
    gl.bindBuffer(gl.ARRAY_BUFFER, layer.pos);
    gl.bufferData(gl.ARRAY_BUFFER, positions, gl.DYNAMIC_DRAW);
    gl.bindBuffer(gl.ARRAY_BUFFER, layer.nrm);
    gl.bufferData(gl.ARRAY_BUFFER, vertexNormals(positions, layer.indices), gl.DYNAMIC_DRAW);
    this.draw();
  }

  setColors(name, colors) {
    const gl = this.gl;
    const layer = this.layers.get(name);
    gl.bindBuffer(gl.ARRAY_BUFFER, layer.col);
    gl.bufferData(gl.ARRAY_BUFFER, colors, gl.DYNAMIC_DRAW);
    this.draw();
  }

  /** Points the shared camera at everything this viewer shows. */
  frame() {
    let lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (const l of this.layers.values()) {
      const p = l.positions;
      for (let i = 0; i < p.length; i += 3) {
        for (let k = 0; k < 3; k++) {
          lo[k] = Math.min(lo[k], p[i + k]);
          hi[k] = Math.max(hi[k], p[i + k]);
        }
      }
    }
    if (!Number.isFinite(lo[0])) return;
    const c = this.camera;
    c.target = [0, 1, 2].map((k) => (lo[k] + hi[k]) / 2);
    c.radius = Math.max(1e-6, Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2);
    c.distance = c.radius * 2.6;
    c.changed();
  }

  draw() {
    const gl = this.gl, c = this.camera;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(this.canvas.clientWidth * dpr));
    const h = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
    gl.viewport(0, 0, w, h);
    gl.clearColor(0.97, 0.97, 0.98, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    gl.useProgram(this.program);
    const near = Math.max(c.distance - 3 * c.radius, c.distance * 0.01);
    const far = c.distance + 3 * c.radius;
    const f = 1 / Math.tan((35 * Math.PI) / 360);
    const aspect = w / h;
    const proj = new Float32Array([
      f / aspect, 0, 0, 0,
      0, f, 0, 0,
      0, 0, (far + near) / (near - far), -1,
      0, 0, (2 * far * near) / (near - far), 0,
    ]);
    const u = (n) => gl.getUniformLocation(this.program, n);
    gl.uniformMatrix4fv(u("uView"), false, c.view());
    gl.uniformMatrix4fv(u("uProj"), false, proj);
    const layers = [...this.layers.values()].sort((a, b) => b.alpha - a.alpha);
    for (const l of layers) {
      const opaque = l.alpha >= 1;
      gl.depthMask(opaque);
      if (opaque) gl.disable(gl.BLEND);
      else {
        gl.enable(gl.BLEND);
        gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
      }
      gl.uniform1f(u("uAlpha"), l.alpha);
      for (const [name, buf] of [["aPos", l.pos], ["aNormal", l.nrm], ["aColor", l.col]]) {
        const loc = gl.getAttribLocation(this.program, name);
        gl.bindBuffer(gl.ARRAY_BUFFER, buf);
        gl.enableVertexAttribArray(loc);
        gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 0, 0);
      }
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, l.idx);
      gl.drawElements(gl.TRIANGLES, l.count, l.indexType, 0);
    }
    gl.depthMask(true);
  }

  bindMouse() {
    const cv = this.canvas;
    let drag = null;
    cv.addEventListener("contextmenu", (e) => e.preventDefault());
    cv.addEventListener("pointerdown", (e) => {
      drag = { x: e.clientX, y: e.clientY, pan: e.button === 2 || e.shiftKey };
      cv.setPointerCapture(e.pointerId);
    });
    cv.addEventListener("pointerup", () => (drag = null));
    cv.addEventListener("pointermove", (e) => {
      if (!drag) return;
      const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      drag.x = e.clientX;
      drag.y = e.clientY;
      const c = this.camera;
      if (drag.pan) {
        const [r, up] = c.axes();
        const s = (2 * c.distance * Math.tan((35 * Math.PI) / 360)) / Math.max(1, cv.clientHeight);
        for (let k = 0; k < 3; k++) c.target[k] += (-dx * r[k] + dy * up[k]) * s;
      } else {
        c.yaw -= dx * 0.01;
        c.pitch = Math.max(-1.55, Math.min(1.55, c.pitch + dy * 0.01));
      }
      c.changed();
    });
    cv.addEventListener("wheel", (e) => {
      e.preventDefault();
      const c = this.camera;
      c.distance = Math.max(c.radius * 0.2, Math.min(c.radius * 20, c.distance * Math.exp(e.deltaY * 0.001)));
      c.changed();
    }, { passive: false });
  }
}

/** A mesh in the API's JSON form ({vertices, faces}) as typed arrays. */
export function meshArrays(json) {
  const n = json.vertices.length;
  const positions = new Float32Array(n * 3);
  json.vertices.forEach((v, i) => positions.set(v, 3 * i));
  const indices = new Uint32Array(json.faces.length * 3);
  json.faces.forEach((f, i) => indices.set(f, 3 * i));
  return { positions, indices };
}
