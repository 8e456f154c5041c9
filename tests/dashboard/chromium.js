// Debian's Chromium (/usr/bin/chromium), headless, through playwright-core from
// dashboard/node_modules: no browser download, a fresh profile each time, no background
// traffic. Shared by browser.js (the test) and screenshot.js (the demo's README figure).
"use strict";
const fs = require("fs");
const os = require("os");
const path = require("path");
const { chromium } = require(path.join(__dirname, "..", "..", "dashboard", "node_modules", "playwright-core"));

const ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
              "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"];

// Returns {page, close}; close() ends the browser and removes its profile.
async function launch(executablePath, viewport) {
  const profile = fs.mkdtempSync(path.join(os.tmpdir(), "aemc-chromium-"));
  let context;
  try {
    context = await chromium.launchPersistentContext(profile, {
      executablePath, headless: true, args: ARGS, viewport: viewport || { width: 1400, height: 1000 },
    });
  } catch (e) {
    fs.rmSync(profile, { recursive: true, force: true });
    throw e;
  }
  const page = context.pages()[0] || (await context.newPage());
  return {
    page,
    close: async () => {
      await context.close();
      fs.rmSync(profile, { recursive: true, force: true });
    },
  };
}

module.exports = { launch };
