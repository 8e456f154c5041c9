// A screenshot of the live dashboard for scripts/demo --screenshot: opens the page, prints
// "ready" once it is connected to the broker, and takes the screenshot when a line arrives on
// stdin (the demo sends it near the end of its run; the page must have a plant with points).
//   node screenshot.js URL FILE [CHROMIUM]
"use strict";
const fs = require("fs");
const path = require("path");
const readline = require("readline");
const { launch } = require("./chromium");

async function main() {
  const [url, file, exe] = process.argv.slice(2);
  if (!url || !file) throw new Error("usage: node screenshot.js URL FILE [CHROMIUM]");
  const lines = readline.createInterface({ input: process.stdin });
  const go = new Promise((resolve) => lines.once("line", resolve));
  const b = await launch(exe || "/usr/bin/chromium");
  try {
    await b.page.goto(url);
    await b.page.waitForFunction(
      () => document.getElementById("conn-state").textContent === "connected", null,
      { timeout: 20000, polling: 100 });
    console.log("ready");
    await go;
    await b.page.waitForFunction(() => {
      const d = window.aemcDashboard;
      return [...d.plants.values()].some((p) => p.states > 0 && p.meas > 25);
    }, null, { timeout: 5000, polling: 200 });
    fs.mkdirSync(path.dirname(path.resolve(file)), { recursive: true });
    await b.page.screenshot({ path: file, fullPage: true });
  } finally {
    lines.close();
    await b.close();
  }
}

main().catch((e) => {
  console.error(`screenshot.js: ${e.message}`);
  process.exit(1);
});
