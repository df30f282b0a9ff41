// The v1 API as the dashboard uses it: the API key (kept in sessionStorage for this browser
// session, sent as `Authorization: Bearer`), problem+json errors, uploads with progress, and
// job events read from the SSE stream through fetch (EventSource cannot send a header).

const KEY = "aorta-ssm-api-key";

export function apiKey() {
  return sessionStorage.getItem(KEY) || "";
}

export function setApiKey(k) {
  if (k) sessionStorage.setItem(KEY, k.trim());
  else sessionStorage.removeItem(KEY);
}

function headers(extra) {
  const h = Object.assign({}, extra || {});
  const k = apiKey();
  if (k) h["Authorization"] = "Bearer " + k;
  return h;
}

/** An error of the API, in the words of its problem+json body. */
export class ApiError extends Error {
  constructor(status, problem) {
    const p = problem || {};
    super(p.detail || p.title || "HTTP " + status);
    this.status = status;
    this.problem = p;
  }
  describe() {
    const p = this.problem;
    const title = p.title ? p.title + ": " : "";
    const code = p.code ? " (" + p.code + ")" : "";
    return title + this.message + code;
  }
}

// Who wants to hear that the server asked for a key (401).
const keyListeners = [];
export function onKeyNeeded(f) {
  keyListeners.push(f);
}

async function problemOf(resp) {
  let body = null;
  try {
    const text = await resp.text();
    body = text ? JSON.parse(text) : null;
  } catch (_) {
    body = null;
  }
  if (resp.status === 401) keyListeners.forEach((f) => f());
  return new ApiError(resp.status, body || { title: resp.statusText, status: resp.status });
}

/** A request to this server; resolves to the Response when it is 2xx, throws ApiError. */
export async function request(method, path, { body, json, headers: extra, signal } = {}) {
  const h = headers(extra);
  let payload = body;
  if (json !== undefined) {
    h["Content-Type"] = "application/json";
    payload = JSON.stringify(json);
  }
  const resp = await fetch(path, { method, headers: h, body: payload, signal });
  if (!resp.ok) throw await problemOf(resp);
  return resp;
}

export async function getJson(path) {
  return (await request("GET", path)).json();
}

export async function postJson(path, json) {
  return (await request("POST", path, { json })).json();
}

export async function getBuffer(path) {
  return (await request("GET", path)).arrayBuffer();
}

/** A blob: URL of what `path` returns (images that need the key). */
export async function objectUrl(path) {
  const blob = await (await request("GET", path)).blob();
  return URL.createObjectURL(blob);
}

/** Saves what a request returns as a file, through a blob link. */
export async function download(method, path, fileName, json) {
  const resp = await request(method, path, { json });
  const blob = await resp.blob();
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = fileName;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 10000);
}

/** Uploads a file to /v1/meshes with progress (0..1) reports; resolves to the mesh JSON. */
export function uploadMesh(file, onProgress) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    const q = new URLSearchParams({ name: file.name });
    xhr.open("POST", "/v1/meshes?" + q.toString());
    const k = apiKey();
    if (k) xhr.setRequestHeader("Authorization", "Bearer " + k);
    xhr.setRequestHeader("Content-Type", "application/octet-stream");
    xhr.upload.onprogress = (e) => {
      if (e.lengthComputable) onProgress(e.loaded / e.total);
    };
    xhr.onload = () => {
      let body = null;
      try {
        body = JSON.parse(xhr.responseText);
      } catch (_) {
        body = null;
      }
      if (xhr.status >= 200 && xhr.status < 300) {
        onProgress(1);
        resolve(body);
      } else {
        if (xhr.status === 401) keyListeners.forEach((f) => f());
        reject(new ApiError(xhr.status, body || { title: xhr.statusText }));
      }
    };
    xhr.onerror = () => reject(new ApiError(0, { title: "Network error", detail: "the upload did not reach the server" }));
    xhr.send(file);
  });
}

/**
 * Follows a job's SSE stream: `onJob(job)` for every `job` event, until the job ends or
 * `signal` aborts. Resolves to the last job seen.
 */
export async function followJob(id, onJob, signal) {
  const resp = await request("GET", "/v1/jobs/" + id + "/events", {
    headers: { Accept: "text/event-stream" },
    signal,
  });
  const reader = resp.body.getReader();
  const decoder = new TextDecoder();
  let buffer = "";
  let last = null;
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buffer += decoder.decode(value, { stream: true });
    let cut;
    while ((cut = buffer.indexOf("\n\n")) >= 0) {
      const block = buffer.slice(0, cut);
      buffer = buffer.slice(cut + 2);
      let event = "message";
      const data = [];
      for (const line of block.split("\n")) {
        if (line.startsWith("event:")) event = line.slice(6).trim();
        else if (line.startsWith("data:")) data.push(line.slice(5).replace(/^ /, ""));
      }
      if (event === "job" && data.length) {
        last = JSON.parse(data.join("\n"));
        onJob(last);
      }
    }
  }
  return last;
}
