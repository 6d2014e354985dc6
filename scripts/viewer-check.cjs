// Opens one of2 recording with the shipped layout in a real Foxglove-compatible viewer (a
// Lichtblick web build) in headless Chromium and fails on anything the viewer refuses.
// Run through scripts/viewer-check.sh, which makes the recording and finds the tools.
//
//   node viewer-check.cjs --web DIR --recording FILE --layout FILE --shots DIR
//
// Serves DIR (the viewer) and the two files on 127.0.0.1 (a free port, HTTP Range support:
// the viewer reads a remote MCAP file by ranges), opens
// ?ds=remote-file&ds.url=…&layoutUrl=…, waits for the recording to load, plays it to its
// end, then reads the viewer's Alerts list and the console. Fails (exit 1) on any console
// error, on any alert (the data source's or a panel's) other than the viewer's performance
// notice for topics above 60 Hz (the bus channels are 1 kHz by design), and when a topic the
// layout names is not listed. Saves viewer-3d.png, viewer-plot.png (the elbow's q and q_d)
// and viewer-full.png in --shots, and prints what it counted (topics, alerts, console errors).

"use strict";

const fs = require("fs");
const http = require("http");
const os = require("os");
const path = require("path");

const args = {};
for (let i = 2; i < process.argv.length; i += 2) {
  args[process.argv[i].replace(/^--/, "")] = process.argv[i + 1];
}
for (const need of ["web", "recording", "layout", "shots", "playwright"]) {
  if (!args[need]) {
    console.error(`viewer-check: --${need} is required`);
    process.exit(2);
  }
}
const { chromium } = require(args.playwright);

// Alerts that say nothing about our files' validity: the viewer's notice that a topic runs
// above 60 Hz (joint states, commands, references and telemetry are 1 kHz: the control loop).
const ALLOWED_ALERTS = [/^High frequency topics detected/];
const LOAD_TIMEOUT_MS = Number(process.env.VIEWER_CHECK_TIMEOUT_S ?? 240) * 1000;

const TYPES = {
  ".html": "text/html", ".js": "text/javascript", ".mjs": "text/javascript", ".css": "text/css",
  ".json": "application/json", ".wasm": "application/wasm", ".svg": "image/svg+xml",
  ".png": "image/png", ".ico": "image/x-icon", ".woff": "font/woff", ".woff2": "font/woff2",
  ".ttf": "font/ttf", ".map": "application/json", ".txt": "text/plain",
};

function serve(root, files) {
  // files: URL path → local file, served beside the viewer's own files
  return http.createServer((req, res) => {
    const url = new URL(req.url, "http://127.0.0.1");
    let file = files[url.pathname];
    if (file === undefined) {
      const rel = decodeURIComponent(url.pathname).replace(/^\/+/, "") || "index.html";
      file = path.resolve(root, rel);
      if (!file.startsWith(path.resolve(root)) || !fs.existsSync(file) || fs.statSync(file).isDirectory()) {
        file = path.join(root, "index.html"); // the viewer's own routes
      }
    }
    const size = fs.statSync(file).size;
    const headers = {
      "Content-Type": TYPES[path.extname(file)] ?? "application/octet-stream",
      "Accept-Ranges": "bytes",
      "Cache-Control": "no-store",
    };
    const range = /^bytes=(\d*)-(\d*)$/.exec(req.headers.range ?? "");
    let start = 0;
    let end = size - 1;
    let status = 200;
    if (range) {
      start = range[1] === "" ? Math.max(0, size - Number(range[2])) : Number(range[1]);
      end = range[1] !== "" && range[2] !== "" ? Math.min(Number(range[2]), size - 1) : size - 1;
      if (start > end || start >= size) {
        res.writeHead(416, { "Content-Range": `bytes */${size}` });
        res.end();
        return;
      }
      status = 206;
      headers["Content-Range"] = `bytes ${start}-${end}/${size}`;
    }
    headers["Content-Length"] = String(end - start + 1);
    res.writeHead(status, headers);
    if (req.method === "HEAD") {
      res.end();
      return;
    }
    fs.createReadStream(file, { start, end }).pipe(res);
  });
}

async function main() {
  const layout = JSON.parse(fs.readFileSync(args.layout, "utf8"));
  const server = serve(args.web, { "/of2/recording.mcap": args.recording, "/of2/of2-layout.json": args.layout });
  await new Promise((resolve) => server.listen(0, "127.0.0.1", resolve));
  const base = `http://127.0.0.1:${server.address().port}`;
  const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), "of2-viewer-check-"));
  const failures = [];
  const consoleErrors = [];
  const counts = { topics: 0, listed: 0, alerts: 0, allowed: 0 }; // for the summary line
  const context = await chromium.launchPersistentContext(userDataDir, {
    executablePath: args.chromium,
    headless: true,
    viewport: { width: 1600, height: 1000 },
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
      "--disable-background-networking", "--disable-component-update", "--disable-sync",
      // software WebGL for the 3D panel (no GPU here)
      "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
  });
  const page = context.pages()[0] ?? (await context.newPage());
  try {
    page.on("console", (msg) => {
      if (msg.type() === "error") {
        consoleErrors.push(msg.text());
      }
    });
    page.on("pageerror", (err) => consoleErrors.push(`uncaught: ${err.message}`));
    const url = `${base}/?ds=remote-file&ds.url=${encodeURIComponent(`${base}/of2/recording.mcap`)}` +
      `&layoutUrl=${encodeURIComponent(`${base}/of2/of2-layout.json`)}`;
    const t0 = Date.now();
    await page.goto(url, { waitUntil: "load" });
    const play = page.getByRole("button", { name: "Play", exact: true });
    await play.waitFor({ state: "visible", timeout: LOAD_TIMEOUT_MS });
    await page.locator("[data-testid~='3D!of2arm']").waitFor({ timeout: LOAD_TIMEOUT_MS });
    // The whole file read: the timeline's loaded range spans it and the loading stripe is gone.
    // (A file with a refused channel may never get there: the alerts below then say why.)
    const loaded = await page.waitForFunction(() =>
      !document.querySelector("[data-testid='progress-plot']") &&
      [...document.querySelectorAll("div[style*='left: 0%']")].some((e) => parseFloat(e.style.width) >= 99.9),
    undefined, { timeout: LOAD_TIMEOUT_MS, polling: 500 }).then(() => true, () => false);
    const elapsed = () => ((Date.now() - t0) / 1000).toFixed(1);
    if (loaded) {
      console.log(`viewer-check: recording and layout loaded in ${elapsed()} s`);
      // Play to the end (at true speed), so that every panel has seen every message.
      await play.click();
      await page.getByRole("button", { name: "Pause", exact: true }).waitFor({ state: "visible", timeout: 10000 });
      await page.getByRole("button", { name: "Play", exact: true }).waitFor({ state: "visible", timeout: LOAD_TIMEOUT_MS });
      console.log(`viewer-check: played to the end at ${elapsed()} s`);
      await page.waitForTimeout(2000); // the last frame renders
    } else {
      failures.push(`the viewer had not read the whole file after ${elapsed()} s`);
    }

    fs.mkdirSync(args.shots, { recursive: true });
    const threeD = page.locator("[data-testid~='3D!of2arm']");
    await threeD.screenshot({ path: path.join(args.shots, "viewer-3d.png") });
    const plotId = Object.keys(layout.configById).find((id) =>
      (layout.configById[id].paths ?? []).some((p) => p.value.includes("reference.q_d")));
    await page.locator(`[data-testid~='${plotId}']`).screenshot({ path: path.join(args.shots, "viewer-plot.png") });
    await page.screenshot({ path: path.join(args.shots, "viewer-full.png") });

    // The Alerts list holds the data source's alerts (topic and schema errors) and every
    // panel's own (the 3D panel's notice about transform topics without preloading).
    await page.getByRole("tab", { name: /Alerts/ }).or(page.getByText("Alerts", { exact: true })).first().click();
    await page.waitForTimeout(500);
    const alertsText = await page.locator("[class*='AlertsList'], .MuiAccordionSummary-content")
      .allInnerTexts().catch(() => []);
    const alerts = [...new Set(alertsText.map((s) => s.trim()).filter(Boolean))];
    for (const a of alerts) {
      if (/No alerts found/i.test(a)) continue;
      counts.alerts += 1;
      if (ALLOWED_ALERTS.some((re) => re.test(a))) {
        counts.allowed += 1;
        console.log(`viewer-check: allowed alert: ${a.split("\n")[0]}`);
      } else {
        failures.push(`alert: ${a.replace(/\s+/g, " ")}`);
      }
    }
    // Every topic the layout names is listed by the viewer (a refused schema drops its topic).
    await page.getByText("Topics", { exact: true }).first().click();
    await page.waitForTimeout(500);
    const listed = await page.locator("body").innerText();
    const wanted = new Set();
    for (const cfg of Object.values(layout.configById)) {
      for (const p of cfg.paths ?? []) wanted.add(p.value.split(".")[0]);
      for (const t of Object.keys(cfg.topics ?? {})) wanted.add(t);
      if (cfg.topicToRender) wanted.add(cfg.topicToRender);
    }
    counts.topics = wanted.size;
    for (const t of wanted) {
      if (listed.includes(t)) {
        counts.listed += 1;
      } else {
        failures.push(`topic ${t} is not listed by the viewer`);
      }
    }
    await page.screenshot({ path: path.join(args.shots, "viewer-topics.png") });
  } catch (err) {
    fs.mkdirSync(args.shots, { recursive: true });
    await page.screenshot({ path: path.join(args.shots, "viewer-failure.png") }).catch(() => {});
    const ranges = await page.evaluate(() => [...document.querySelectorAll("div[style*='width:']")]
      .map((e) => e.getAttribute("style")).filter((s) => s.includes("%")).slice(0, 10)).catch(() => []);
    throw new Error(`${err.message}\n(page state in viewer-failure.png; width styles: ${JSON.stringify(ranges)})`);
  } finally {
    await context.close();
    server.close();
    fs.rmSync(userDataDir, { recursive: true, force: true });
  }
  const distinct = [...new Set(consoleErrors)];
  // What was counted, pass or fail (docs/recordings.md quotes this line from a run).
  console.log(`viewer-check: ${counts.listed} of the ${counts.topics} topics the layout names listed; ` +
    `${counts.alerts} alert(s), ${counts.allowed} of them allowed; ` +
    `${consoleErrors.length} console error(s), ${distinct.length} distinct`);
  for (const e of distinct.slice(0, 20)) {
    failures.push(`console error (${consoleErrors.filter((x) => x === e).length}×): ${e.slice(0, 300)}`);
  }
  if (failures.length > 0) {
    for (const f of failures) console.error(`viewer-check: FAIL ${f}`);
    process.exit(1);
  }
  console.log(`viewer-check: ok (screenshots in ${args.shots})`);
}

main().catch((err) => {
  console.error(`viewer-check: ${err.stack ?? err}`);
  process.exit(1);
});
