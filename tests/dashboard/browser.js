// Drives the live dashboard in Debian's headless Chromium with playwright-core (no browser
// download: /usr/bin/chromium). Run by tests/dashboard/dashboard_test.py during a real loop;
// prints one "ok"/"FAIL" line per check and, last, one line "RESULT {json}" for the harness.
//
//   node browser.js --url URL --plant ID --target R --user U --password P --bound S
//                   --tolerance M --v-max V --ramp-s S --screenshot FILE
//                   [--chromium /usr/bin/chromium]
"use strict";
const fs = require("fs");
const path = require("path");
const { launch } = require("./chromium");

function args() {
  const a = { chromium: "/usr/bin/chromium" };
  const argv = process.argv.slice(2);
  for (let i = 0; i < argv.length; i += 2) {
    if (!argv[i].startsWith("--") || i + 1 >= argv.length) throw new Error(`bad argument ${argv[i]}`);
    a[argv[i].slice(2)] = argv[i + 1];
  }
  for (const k of ["url", "plant", "target", "user", "password", "bound", "tolerance", "v-max",
                   "ramp-s", "screenshot"]) {
    if (a[k] === undefined) throw new Error(`missing --${k}`);
  }
  return a;
}

const failures = [];
function check(ok, what) {
  console.log(`  ${ok ? "ok  " : "FAIL"}  ${what}`);
  if (!ok) failures.push(what);
  return ok;
}

async function waitFor(page, fn, arg, timeoutMs) {
  try {
    await page.waitForFunction(fn, arg, { timeout: timeoutMs, polling: 100 });
    return true;
  } catch (e) {
    return false;
  }
}

// What the dashboard holds for one plant, read from its live object and its DOM.
function snapshot(page, id) {
  return page.evaluate((id) => {
    const p = window.aemcDashboard.plants.get(id);
    if (!p) return null;
    const cell = (k) => document.querySelector(`#plant-${id} [data-field="${k}"]`).textContent;
    return {
      meas: p.meas, states: p.states, cmds: p.cmds,
      posRows: p.pos.data[0].length, cmdRows: p.cmd.data[0].length, tiRows: p.ti.data[0].length,
      delayRows: p.delay.data[0].length,
      last: p.last, position: p.series.position.slice(-50), estimate: p.series.estimate.slice(-10),
      references: p.series.reference.length,
      cells: { position: cell("position"), estimate: cell("estimate"), reference: cell("reference"),
               target: cell("target"),
               u: cell("u"), Ti_ms: cell("Ti_ms"), delay: cell("delay"), received: cell("received"),
               meas: cell("meas") },
      counters: p.counters || {},
      canvases: document.querySelectorAll(`#plant-${id} canvas`).length,
    };
  }, id);
}

async function submitTarget(page, r, user, password) {
  await page.fill("#target-r", String(r));
  await page.fill("#target-user", user);
  await page.fill("#target-password", password);
  await page.evaluate(() => { window.aemcDashboard.lastTarget = null; });
  await page.click("#target-button");
  await waitFor(page, () => window.aemcDashboard.lastTarget !== null, null, 10000);
  return page.evaluate(() => ({
    result: window.aemcDashboard.lastTarget,
    text: document.getElementById("target-result").textContent,
    cls: document.getElementById("target-result").className,
  }));
}

function median(a) {
  const s = [...a].sort((x, y) => x - y);
  return s.length ? s[Math.floor(s.length / 2)] : NaN;
}

async function main() {
  const a = args();
  const target = Number(a.target);
  const bound = Number(a.bound);
  const tol = Number(a.tolerance);
  const id = a.plant;
  const result = { target_published_ms: null, reached_after_s: null };
  const browser = await launch(a.chromium);
  try {
    const page = browser.page;
    const pageErrors = [];
    page.on("pageerror", (e) => pageErrors.push(e.message));
    const outside = [];
    page.on("request", (req) => {
      const u = new URL(req.url());
      // blob: URLs are the page's own (mqtt.js' worker timer), made in the page.
      if (u.protocol !== "blob:" && u.hostname !== "127.0.0.1") outside.push(req.url());
    });
    await page.goto(a.url);

    check(await waitFor(page, () => document.getElementById("conn-state").textContent === "connected",
                        null, 10000), "the page connected to the broker over MQTT WebSockets");
    const sel = `#plant-${id}`;
    const arrived = await waitFor(page, (s) => {
      const c = document.querySelector(s);
      return c && Number(c.dataset.meas) > 25;
    }, sel, 15000);
    check(arrived, `plant ${id}: more than 25 live measurements arrived on the page`);
    const s1 = await snapshot(page, id);
    await page.waitForTimeout(1500);
    const s2 = await snapshot(page, id);
    if (!s1 || !s2) throw new Error(`no plant ${id} on the page`);
    // 1.5 s at 25 Hz is 37 samples less what the 20 % loss drops; 5 states at 5 Hz.
    check(s2.meas - s1.meas >= 15, `measurements keep arriving: ${s1.meas} -> ${s2.meas} in 1.5 s`);
    check(s2.states - s1.states >= 3, `states keep arriving: ${s1.states} -> ${s2.states} in 1.5 s`);
    check(s2.references - s1.references >= 3 && Number.isFinite(Number(s2.cells.reference)),
          `reference points (state r_ref) keep arriving: ${s1.references} -> ${s2.references} ` +
          `in 1.5 s, shown ${s2.cells.reference}`);
    check(s2.cmds > s1.cmds, `commands keep arriving: ${s1.cmds} -> ${s2.cmds}`);
    check(s2.posRows > s1.posRows && s2.cmdRows > s1.cmdRows && s2.tiRows > s1.tiRows,
          `chart rows grow (position ${s1.posRows} -> ${s2.posRows}, command ${s1.cmdRows} -> ` +
          `${s2.cmdRows}, T_i ${s1.tiRows} -> ${s2.tiRows})`);
    check(s2.cells.meas !== s1.cells.meas && s2.cells.received !== s1.cells.received,
          `readouts update: meas ${s1.cells.meas} -> ${s2.cells.meas}, received ` +
          `${s1.cells.received} -> ${s2.cells.received}`);
    check(s2.canvases >= 4, `four charts drawn (${s2.canvases} canvases)`);
    check(s2.last.Ti_ms !== null && s2.last.Ti_ms >= 30 && s2.last.Ti_ms <= 1000,
          `T_i from the stamps is plausible for 40 ms sampling with loss: ${s2.last.Ti_ms} ms`);
    const delayOk = await waitFor(page, (id) => {
      const p = window.aemcDashboard.plants.get(id);
      return p && p.last.delay_s !== null;
    }, id, 10000);
    const s3 = await snapshot(page, id);
    check(delayOk && Math.abs(s3.last.delay_s - 0.83) < 0.083,
          `learned delay shown: ${s3.cells.delay} s (Table II: 0.83 s, within 10 %)`);
    const srv = await page.evaluate(() => [...window.aemcDashboard.servers.entries()].map(
      ([sid, s]) => ({ sid, state: s.status && s.status.state, plants: s.status && s.status.plants })));
    check(srv.some((s) => s.state === "online" && (s.plants || []).includes(id)),
          `server status shown online serving ${id}: ${JSON.stringify(srv)}`);
    check(s3.last.target === 0, `target before the step: ${s3.cells.target}`);

    // Bad input: payloads that are not v1 JSON, or v1 with the wrong types, are skipped and
    // counted (published here on the page's own connection, to topics only the page reads), and
    // the form refuses an r that is not a finite number without publishing it.
    const ignored0 = await page.evaluate(() => window.aemcDashboard.ignored);
    await page.evaluate((id) => {
      const c = window.aemcDashboard.client;
      const t = `${window.aemcDashboard.prefix}/plant/${id}/state`;
      for (const bad of ["{not json", '{"v":2,"x_hat":[1]}', '{"v":1,"x_hat":"a"}', "[1,2]",
                         '{"v":1,"x_hat":[1],"r_ref":["a"]}']) {
        c.publish(t, bad, { qos: 1 });
      }
      c.publish(`${window.aemcDashboard.prefix}/server/aemc1/counters`, "null", { qos: 1 });
    }, id);
    check(await waitFor(page, (n) => window.aemcDashboard.ignored >= n + 6, ignored0, 5000),
          "6 malformed payloads skipped and counted as ignored");
    const s3b = await snapshot(page, id);
    check(Number.isFinite(Number(s3b.cells.estimate)), `estimate still shown: ${s3b.cells.estimate}`);
    for (const badR of ["abc", "1e999", ""]) {
      await page.fill("#target-r", badR);
      await page.click("#target-button");
      const msg = await page.textContent("#target-result");
      check(msg.includes(`r: "${badR}" is not a finite number`) &&
            (await page.evaluate(() => window.aemcDashboard.lastTarget)) === null,
            `form refuses r = "${badR}" naming the field and value: "${msg}"`);
    }

    // The form: a wrong password is refused at connect, an anonymous publish by the ACL; the
    // operator's credentials publish it.
    const bad = await submitTarget(page, target, a.user, a.password + "-wrong");
    check(bad.result && !bad.result.ok && bad.cls === "bad",
          `wrong password refused and shown: "${bad.text}"`);
    const anon = await submitTarget(page, target, "", "");
    check(anon.result && !anon.result.ok && /not authorized/i.test(anon.text),
          `anonymous publish refused by the ACL and shown: "${anon.text}"`);
    await page.waitForTimeout(500);
    const s4 = await snapshot(page, id);
    check(s4.last.target === 0, `refused targets left the target at 0 (${s4.cells.target})`);
    // The reference holds at the target 0 before the step (it started at the first estimate and
    // ramped there), so the step starts from rest and the profile only rises.
    check(await waitFor(page, (id) => window.aemcDashboard.plants.get(id).last.reference === 0,
                        id, 15000), "reference held at the target 0 before the step");
    const refFrom = await page.evaluate(() => Date.now() / 1000); // rows are trimmed by age
    const good = await submitTarget(page, target, a.user, a.password);
    result.target_published_ms = Date.now();
    check(good.result && good.result.ok && good.cls === "ok", `operator's target acknowledged: "${good.text}"`);
    check(await waitFor(page, (x) => window.aemcDashboard.plants.get(x.id).last.target === x.r,
                        { id, r: target }, 5000), `target on the page follows: r = ${target}`);
    // Reached: the median of the last 25 position measurements (1 s at 25 Hz; the sensor noise
    // is averaged out) and the estimate both within the tolerance of the target.
    const reached = await waitFor(page, (x) => {
      const p = window.aemcDashboard.plants.get(x.id);
      const pos = p.series.position.slice(-25).map((q) => q[1]).sort((u, v) => u - v);
      if (pos.length < 25 || p.last.estimate === null) return false;
      const med = pos[Math.floor(pos.length / 2)];
      return Math.abs(med - x.r) < x.tol && Math.abs(p.last.estimate - x.r) < x.tol;
    }, { id, r: target, tol }, bound * 1000);
    result.reached_after_s = reached ? (Date.now() - result.target_published_ms) / 1000 : null;
    // The reference profile: from 0 it rises to the target at no more than v_max (on the plant
    // clock of its stamps), strictly between for samples during the ramp, then exactly there.
    check(await waitFor(page, (x) => window.aemcDashboard.plants.get(x.id).last.reference === x.r,
                        { id, r: target }, 1000 * Number(a["ramp-s"]) + 5000),
          `reference reached the target r = ${target}`);
    const ref = await page.evaluate((x) => window.aemcDashboard.plants.get(x.id).series.reference
      .filter((q) => q[0] >= x.from), { id, from: refFrom });
    const margin = 0.02 * target;
    const ramp = ref.filter((q) => q[1] > margin && q[1] < target - margin);
    // The ramp lasts ramp-s; states at 5 Hz give 5 per second of it, lost ones aside.
    check(ramp.length >= Math.floor(2 * Number(a["ramp-s"])),
          `reference ramps: ${ramp.length} samples strictly between 0 and ${target} ` +
          `(${ramp.slice(0, 4).map((q) => q[1].toFixed(2)).join(", ")}, ...)`);
    let worst = 0, monotone = true;
    for (let i = 1; i < ref.length; ++i) {
      const dt = (ref[i][2] - ref[i - 1][2]) * 1e-6;
      if (ref[i][1] < ref[i - 1][1]) monotone = false;
      if (dt > 0) worst = Math.max(worst, (ref[i][1] - ref[i - 1][1]) / dt);
    }
    const vmax = Number(a["v-max"]);
    check(monotone && worst <= vmax * (1 + 1e-9),
          `reference rises monotonically at most v_max = ${vmax}: steepest ${worst.toFixed(3)} /s`);
    const s5 = await snapshot(page, id);
    const med = median(s5.position.slice(-25).map((q) => q[1]));
    check(reached, `the page's position trace reached r = ${target} within ${tol} in ` +
          `${result.reached_after_s} s (bound ${bound} s); median of the last 25: ${med.toFixed(3)}, ` +
          `estimate ${s5.cells.estimate}`);
    check(s5.counters.targets_applied >= 1, `server counted the target (targets_applied ${s5.counters.targets_applied})`);
    await page.waitForTimeout(300);
    fs.mkdirSync(path.dirname(a.screenshot), { recursive: true });
    await page.screenshot({ path: a.screenshot, fullPage: true });
    console.log(`  screenshot ${a.screenshot}`);
    // Bad connection settings are refused naming the field and value (the old connection stays).
    for (const [field, value, expect] of [["#broker-url", "http://127.0.0.1:1", 'broker: "http://127.0.0.1:1"'],
                                          ["#prefix", "aemc/+", 'prefix: "aemc/+"']]) {
      const keep = await page.inputValue(field);
      await page.fill(field, value);
      await page.click("#connect-button");
      const msg = await page.textContent("#conn-detail");
      check(msg.includes(expect), `connect refuses ${field.slice(1)} = "${value}": "${msg}"`);
      await page.fill(field, keep);
    }
    const measBefore = (await snapshot(page, id)).meas;
    await page.waitForTimeout(500);
    const badge = await page.textContent("#conn-state");
    check((await snapshot(page, id)).meas > measBefore && badge === "connected",
          `the viewer's connection stayed up (badge "${badge}")`);
    check(pageErrors.length === 0, `no script errors on the page (${pageErrors.join("; ")})`);
    check(outside.length === 0, `every request went to 127.0.0.1 (${outside.slice(0, 3).join(", ")})`);
  } finally {
    await browser.close();
  }
  result.failures = failures;
  console.log(`RESULT ${JSON.stringify(result)}`);
  process.exit(failures.length ? 1 : 0);
}

main().catch((e) => {
  console.log(`  FAIL  ${e.stack || e}`);
  console.log(`RESULT ${JSON.stringify({ failures: [...failures, String(e)] })}`);
  process.exit(1);
});
