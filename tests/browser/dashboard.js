// Drives the dashboard in headless Chromium (Debian's, through playwright-core): uploads three
// synthetic aortas (two through the file chooser, one dropped), trains a model while watching
// its progress bar, moves the first mode slider and checks the canvas, preprocesses a mesh and
// compares two stages, fits a scan and opens the fit; fails on any console error or any
// request that leaves the server. Run by tests/api/browser.rs, which starts the server.
//
// Environment: DASHBOARD_URL, DASHBOARD_FILES (JSON list of paths), DASHBOARD_SHOTS (folder
// for the screenshots), CHROMIUM (the browser), DASHBOARD_KEY (optional API key).

"use strict";
const fs = require("fs");
const os = require("os");
const path = require("path");
const { chromium } = require("playwright-core");

const base = process.env.DASHBOARD_URL;
const files = JSON.parse(process.env.DASHBOARD_FILES);
const shots = process.env.DASHBOARD_SHOTS;
const log = (...a) => console.log("[browser]", ...a);
function check(ok, what) {
  if (!ok) throw new Error("check failed: " + what);
  log("ok:", what);
}

/** Luminance samples and their variance of a canvas (its drawing buffer is preserved). */
async function canvasPixels(page, selector) {
  return page.evaluate((sel) => {
    const c = document.querySelector(sel);
    const t = document.createElement("canvas");
    t.width = c.width;
    t.height = c.height;
    const g = t.getContext("2d");
    g.drawImage(c, 0, 0);
    const d = g.getImageData(0, 0, t.width, t.height).data;
    const lum = [];
    for (let i = 0; i < d.length; i += 4 * 7) lum.push(0.299 * d[i] + 0.587 * d[i + 1] + 0.114 * d[i + 2]);
    const mean = lum.reduce((a, b) => a + b, 0) / lum.length;
    const variance = lum.reduce((a, b) => a + (b - mean) * (b - mean), 0) / lum.length;
    return { lum, variance, width: t.width, height: t.height };
  }, selector);
}

async function settle(page) {
  // Two animation frames: the viewer has drawn what the last event set.
  await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
}

async function waitReady(page) {
  // The page of the current address has finished loading (not the one before it).
  await page.waitForFunction(() => {
    const m = document.getElementById("main");
    const hash = location.hash === "#" ? "" : location.hash;
    return m.dataset.ready && m.dataset.route === hash;
  }, null, { timeout: 120000 });
}

async function main() {
  const profile = fs.mkdtempSync(path.join(os.tmpdir(), "aorta-ssm-chromium-"));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM,
    headless: true,
    viewport: { width: 1400, height: 1000 },
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
      "--disable-background-networking", "--disable-component-update", "--disable-sync"],
  });
  const consoleErrors = [];
  const outside = [];
  let requests = 0;
  context.on("request", (r) => {
    requests += 1;
    const u = r.url();
    if (!(u.startsWith(base + "/") || u === base || u.startsWith("blob:" + base) || u.startsWith("data:"))) outside.push(u);
  });
  const page = context.pages()[0] || (await context.newPage());
  page.on("console", (m) => {
    if (m.type() === "error") consoleErrors.push(m.text());
  });
  page.on("pageerror", (e) => consoleErrors.push("page error: " + e.message));
  page.setDefaultTimeout(120000);
  try {
    await page.goto(base + "/#/meshes");
    if (process.env.DASHBOARD_KEY) {
      // A keyed server: the page's first requests go without a key, get 401, and the page asks
      // for one. The browser logs each refused request as a console error: those, and only
      // those, are expected before the key is entered.
      await page.waitForFunction(() => document.getElementById("key-state").textContent === "this server needs an API key");
      check(true, "the page asks for an API key on a keyed server");
      const refused = consoleErrors.splice(0);
      check(refused.every((m) => m.includes("401")), "before the key only 401s were logged (" + refused.length + ")");
      await page.fill("#api-key", process.env.DASHBOARD_KEY);
      await page.click("#key-form button");
      check((await page.textContent("#key-state")) === "key set for this session", "the key is set for the session");
    }
    await waitReady(page);

    // Upload: two through the file chooser, one by drag and drop.
    await page.setInputFiles("#file-input", files.slice(0, 2));
    const b64 = fs.readFileSync(files[2]).toString("base64");
    const dt = await page.evaluateHandle(([data, name]) => {
      const bytes = Uint8Array.from(atob(data), (c) => c.charCodeAt(0));
      const t = new DataTransfer();
      t.items.add(new File([bytes], name, { type: "model/obj" }));
      return t;
    }, [b64, path.basename(files[2])]);
    await page.dispatchEvent("#dropzone", "drop", { dataTransfer: dt });
    await page.waitForFunction(() => document.querySelectorAll("#mesh-table tbody tr").length === 3 && document.querySelectorAll("#uploads .ok").length === 3);
    const uploaded = await page.$$eval("#uploads progress", (bars) => bars.map((b) => b.value));
    check(uploaded.length === 3 && uploaded.every((v) => v === 1), "three uploads, each progress bar full");

    // Train while watching the progress bar move.
    await page.goto(base + "/#/models");
    await waitReady(page);
    await page.selectOption("#train-form select[name=method]", "none");
    await page.fill("#train-form input[name=landmarks]", "21");
    await page.fill("#train-form input[name=name]", "browser test");
    await page.click("#train-form button[type=submit]");
    await page.waitForSelector("#train-job progress");
    const seen = [];
    for (;;) {
      const s = await page.$eval("#train-job .job", (b) => ({ state: b.dataset.state, value: b.querySelector("progress").value, stage: b.querySelector(".stage").textContent }));
      if (!seen.length || seen[seen.length - 1].value !== s.value) seen.push(s);
      if (["succeeded", "failed", "cancelled"].includes(s.state)) break;
      await page.waitForTimeout(50);
    }
    log("progress seen:", seen.map((s) => s.value.toFixed(3) + (s.stage ? " " + s.stage : "")).join(" | "));
    check(seen[seen.length - 1].state === "succeeded", "the training job succeeded");
    // The server reads the job every 200 ms for its event stream, and this three-shape training
    // itself now ends within one such period on a quiet machine (the bar then shows the wait for
    // the preprocessing jobs, then full): one value strictly between 0 and 1 is what the bar
    // can be relied on to show, not more.
    const between = new Set(seen.filter((s) => s.value > 0 && s.value < 1).map((s) => s.value));
    check(between.size >= 1, "the progress bar moved through " + between.size + " intermediate values");
    check(seen.some((s) => s.stage.includes("stage:")), "the bar named a stage");

    // The model page: the mean drawn, the first slider deforms it.
    await page.click("#open-model");
    await waitReady(page);
    await page.waitForSelector("#model-canvas");
    await page.waitForFunction(() => [...document.querySelectorAll("img.chart")].length === 5 && [...document.querySelectorAll("img.chart")].every((i) => i.complete && i.naturalWidth > 0));
    await settle(page);
    const before = await canvasPixels(page, "#model-canvas");
    check(before.variance > 20, "the model canvas is drawn (luminance variance " + before.variance.toFixed(1) + ")");
    await page.fill("#mode-0", "3");
    await page.waitForFunction(() => document.getElementById("main").dataset.deformed === "true");
    await settle(page);
    const after = await canvasPixels(page, "#model-canvas");
    let changed = 0;
    for (let i = 0; i < before.lum.length; i++) if (Math.abs(before.lum[i] - after.lum[i]) > 8) changed += 1;
    const share = changed / before.lum.length;
    check(after.variance > 20 && share > 0.005, "moving mode 1 to +3 sd changed " + (100 * share).toFixed(2) + " % of the picture");
    await page.screenshot({ path: path.join(shots, "dashboard-model.png"), fullPage: true });

    // Fit the third scan and open the fit.
    const third = await page.$$eval("#fit-mesh option", (o) => o.map((x) => x.value));
    await page.selectOption("#fit-mesh", third[0]);
    await page.click("#fit-start");
    await page.waitForSelector("#open-fit", { timeout: 240000 });
    await page.click("#open-fit");
    await waitReady(page);
    await page.waitForFunction(() => document.getElementById("main").dataset.fitShown);
    await settle(page);
    const fit = await canvasPixels(page, "#fit-canvas");
    check(fit.variance > 20, "the fit canvas is drawn (luminance variance " + fit.variance.toFixed(1) + ")");
    check((await page.$$("#fit-stats tbody tr")).length >= 2, "the fit page shows distances both ways");
    await page.screenshot({ path: path.join(shots, "dashboard-fit.png"), fullPage: true });

    // Preprocess a mesh from its page and compare the raw mesh with the trimmed stage.
    await page.goto(base + "/#/meshes");
    await waitReady(page);
    await page.click("#mesh-table tbody tr");
    await waitReady(page);
    await page.click("#preprocess");
    await page.waitForFunction(() => document.getElementById("main").dataset.stagesShown, null, { timeout: 240000 });
    await settle(page);
    const stages = await page.$$eval("#stage-compare canvas", (c) => c.length);
    check(stages === 2, "two stage views side by side");
    const shown = await page.evaluate(() => document.getElementById("main").dataset.stagesShown);
    check(shown === "raw>trimmed", "raw against trimmed (" + shown + ")");
    await page.screenshot({ path: path.join(shots, "dashboard-preprocess.png"), fullPage: true });

    // Jobs page lists the jobs with their bars.
    await page.goto(base + "/#/jobs");
    await waitReady(page);
    check((await page.$$("#job-list progress")).length >= 3, "the jobs page lists the jobs");

    check(consoleErrors.length === 0, "no console error" + (consoleErrors.length ? ": " + consoleErrors.join(" / ") : ""));
    check(outside.length === 0, "all " + requests + " requests stayed on the server" + (outside.length ? ": " + outside.join(", ") : ""));
  } finally {
    await context.close();
    fs.rmSync(profile, { recursive: true, force: true });
  }
}

main().then(() => log("done"), (e) => {
  console.error("[browser] FAILED:", e && e.stack ? e.stack : e);
  process.exit(1);
});
