// aemc live dashboard: subscribes to the wire contract's topics (docs/protocol.md) over MQTT
// WebSockets and plots each plant's loop with uPlot.
//
//   {prefix}/plant/+/meas       position: y[0] at arrival; T_i from consecutive received stamps
//   {prefix}/plant/+/cmd        the command u[0] at arrival
//   {prefix}/plant/+/state      estimate x_hat[0] and reference r_ref[0] (both at plant_t_us),
//                               T_s (the server's latest T_i), delay_s, counters
//   {prefix}/plant/+/target     the operator's target r (retained), also what the form publishes
//   {prefix}/plant/+/status     the plant's availability (retained, last will)
//   {prefix}/server/+/status    the server's availability, version and plants (retained)
//   {prefix}/server/+/counters  the server-wide counters (aemc-server's extension)
//
// Charts are on the browser's arrival time. The state's estimate and reference share one stamp
// (plant_t_us), so they go on the same row at the state's arrival; the target is a step from
// its arrival, the reference the profile the controller tracks towards it. Nothing here is
// loaded from outside the page's own origin: mqtt.js and uPlot come from node_modules
// (scripts/setup, npm, pinned versions).
/* global mqtt, uPlot */
"use strict";

const params = new URLSearchParams(window.location.search);
const ID_RE = /^[A-Za-z0-9_-]{1,64}$/;
const PREFIX_RE = /^[A-Za-z0-9_.-]+(\/[A-Za-z0-9_.-]+)*$/;

const dash = {
  client: null,
  prefix: "aemc/v1",
  windowS: 120,
  messages: 0,
  ignored: 0,
  plants: new Map(),
  servers: new Map(),
  lastTarget: null, // {plant, payload, ok, detail}
};
window.aemcDashboard = dash;

function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") e.className = v;
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

function fmt(v, digits) {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  return Number(v).toFixed(digits);
}

function nowS() {
  return Date.now() / 1000;
}

// ---------------------------------------------------------------------------------------------
// A chart whose series arrive at different instants: one shared x, a row per arrival, null in
// the series that did not arrive then (uPlot joins the gaps with spanGaps). "step" series carry
// their last value on every row (the target).

class LiveChart {
  constructor(parent, title, unit, series) {
    this.names = series.map((s) => s.label);
    this.step = series.map((s) => !!s.step);
    this.current = series.map(() => null);
    this.data = [[], ...series.map(() => [])];
    this.dirty = false;
    const box = el("div", { class: "chart" }, el("h3", {}, title));
    parent.append(box);
    const width = Math.max(300, Math.floor(box.getBoundingClientRect().width) || 420);
    this.plot = new uPlot(
      {
        width,
        height: 170,
        legend: { live: false },
        cursor: { drag: { x: false, y: false } },
        scales: { x: { time: true } },
        axes: [{}, { label: unit, size: 56 }],
        series: [
          {},
          ...series.map((s) => ({
            label: s.label,
            stroke: s.color,
            width: s.width || 1.5,
            spanGaps: true,
            paths: s.points ? () => null : undefined,
            points: s.points ? { show: true, size: 3, fill: s.color, stroke: s.color } : { show: false },
          })),
        ],
      },
      this.data,
      box,
    );
  }

  // values: {seriesIndex: value}; t in seconds.
  add(t, values) {
    this.data[0].push(t);
    for (let i = 0; i < this.names.length; ++i) {
      let v = Object.prototype.hasOwnProperty.call(values, i) ? values[i] : null;
      if (this.step[i]) {
        if (v !== null) this.current[i] = v;
        v = this.current[i];
      }
      this.data[i + 1].push(v);
    }
    this.dirty = true;
  }

  trim(before) {
    let n = 0;
    while (n < this.data[0].length && this.data[0][n] < before) ++n;
    if (n > 0) for (const a of this.data) a.splice(0, n);
  }

  redraw(before) {
    if (!this.dirty) return;
    this.trim(before);
    this.plot.setData(this.data);
    this.dirty = false;
  }
}

// ---------------------------------------------------------------------------------------------
// One card per plant.

class Plant {
  constructor(id) {
    this.id = id;
    this.meas = 0;
    this.states = 0;
    this.cmds = 0;
    this.lastStamp = null;
    this.last = { position: null, estimate: null, reference: null, target: null, mode: null,
                  u: null, Ti_ms: null, Ts_ms: null, delay_s: null, status: null, stateAt: null };
    // [t, value] (reference: [t, value, plant_t_us]), for the test and the readouts
    this.series = { position: [], estimate: [], reference: [] };
    const card = el("div", { class: "plant", id: `plant-${id}` });
    this.badge = el("span", { class: "badge unknown" }, "status: unknown");
    this.age = el("span", { class: "muted" });
    card.append(el("div", { class: "plant-head" }, el("h2", {}, `plant ${id}`), this.badge, this.age));
    this.readouts = el("div", { class: "readouts" });
    this.cells = {};
    const cells = [
      ["position", "position y"], ["estimate", "estimate x̂"], ["reference", "reference r_ref"],
      ["target", "target r"],
      ["u", "command u"], ["Ti_ms", "T_i [ms]"], ["delay", "learned delay [s]"],
      ["received", "received"], ["processed", "processed"], ["commands_sent", "commands sent"],
      ["rejected", "rejected"], ["duplicates", "duplicates"], ["meas", "meas seen here"],
    ];
    for (const [key, label] of cells) {
      this.cells[key] = el("b", { "data-field": key }, "–");
      this.readouts.append(el("div", {}, `${label}: `, this.cells[key]));
    }
    card.append(this.readouts);
    const charts = el("div", { class: "charts" });
    card.append(charts);
    document.getElementById("plants").append(card);
    this.pos = new LiveChart(charts, "position, estimate and reference", "output", [
      { label: "position y (meas)", color: "#9aa7b4", points: true },
      { label: "estimate x̂ (state)", color: "#d62728", width: 2 },
      { label: "reference r_ref (state)", color: "#ff7f0e", width: 2 },
      { label: "target r (target)", color: "#7f7f7f", step: true, width: 1 },
    ]);
    this.cmd = new LiveChart(charts, "command", "u", [{ label: "u[0] (cmd)", color: "#1f77b4" }]);
    this.ti = new LiveChart(charts, "sampling interval T_i", "ms", [
      { label: "T_i from received stamps", color: "#2ca02c", width: 1 },
      { label: "T_s in state", color: "#6b4fa0", points: true },
    ]);
    this.delay = new LiveChart(charts, "learned sample-to-apply delay", "s", [
      { label: "delay_s (state)", color: "#8c564b", width: 2 },
    ]);
    const details = el("details", {}, el("summary", {}, "all counters (state)"));
    this.counterBox = el("div", { class: "counters" });
    details.append(this.counterBox);
    card.append(details);
    card.dataset.meas = "0";
    this.card = card;
    const sel = document.getElementById("target-plant");
    sel.append(el("option", { value: id }, id));
    const none = document.getElementById("no-plants");
    if (none) none.remove();
  }

  onMeas(m, t) {
    if (!Array.isArray(m.y) || typeof m.y[0] !== "number" || (m.ch || 0) !== 0) return false;
    this.meas += 1;
    this.last.position = m.y[0];
    this.series.position.push([t, m.y[0]]);
    this.pos.add(t, { 0: m.y[0] });
    if (typeof m.t_us === "number") {
      if (this.lastStamp !== null && m.t_us > this.lastStamp) {
        this.last.Ti_ms = (m.t_us - this.lastStamp) / 1000;
        this.ti.add(t, { 0: this.last.Ti_ms });
      }
      if (this.lastStamp === null || m.t_us > this.lastStamp) this.lastStamp = m.t_us;
    }
    return true;
  }

  onCmd(c, t) {
    if (!Array.isArray(c.u) || typeof c.u[0] !== "number") return false;
    this.cmds += 1;
    this.last.u = c.u[0];
    this.cmd.add(t, { 0: c.u[0] });
    return true;
  }

  onState(s, t) {
    if (!Array.isArray(s.x_hat) || typeof s.x_hat[0] !== "number") return false;
    // r_ref is optional (absent until the controller has a reference); a present but malformed
    // one makes the state unusable, as the codec rejects it (docs/protocol.md).
    const hasRef = s.r_ref !== undefined;
    if (hasRef && (!Array.isArray(s.r_ref) || !Number.isFinite(s.r_ref[0]))) return false;
    this.states += 1;
    this.last.stateAt = t;
    this.last.estimate = s.x_hat[0];
    this.series.estimate.push([t, s.x_hat[0]]);
    const row = { 1: s.x_hat[0] };
    if (hasRef) {
      row[2] = s.r_ref[0];
      this.last.reference = s.r_ref[0];
      this.series.reference.push([t, s.r_ref[0], s.plant_t_us]);
    }
    this.pos.add(t, row);
    if (typeof s.T_s === "number") {
      this.last.Ts_ms = 1000 * s.T_s;
      this.ti.add(t, { 1: this.last.Ts_ms });
    }
    this.last.delay_s = typeof s.delay_s === "number" ? s.delay_s : null;
    if (this.last.delay_s !== null) this.delay.add(t, { 0: this.last.delay_s });
    if (s.counters && typeof s.counters === "object") this.counters = s.counters;
    return true;
  }

  onTarget(tg, t) {
    if (tg === null) {
      this.last.target = null;
      this.pos.current[3] = null;
      return true;
    }
    if (typeof tg.r !== "number") return false;
    this.last.target = tg.r;
    this.last.mode = tg.mode || "position";
    this.pos.add(t, { 3: tg.r });
    return true;
  }

  onStatus(st) {
    this.last.status = st ? st.state : null;
  }

  render(now) {
    const c = this.counters || {};
    const rejected = Object.entries(c)
      .filter(([k]) => k.startsWith("rejected_"))
      .reduce((a, [, v]) => a + v, 0);
    const set = (k, v) => { this.cells[k].textContent = v; };
    set("position", fmt(this.last.position, 3));
    set("estimate", fmt(this.last.estimate, 3));
    set("reference", fmt(this.last.reference, 3));
    set("target", this.last.target === null ? "–" :
      `${fmt(this.last.target, 3)}${this.last.mode === "velocity" ? " (velocity)" : ""}`);
    set("u", fmt(this.last.u, 2));
    set("Ti_ms", this.last.Ti_ms !== null ? fmt(this.last.Ti_ms, 1) : fmt(this.last.Ts_ms, 1));
    set("delay", this.last.delay_s === null ? "not learned" : fmt(this.last.delay_s, 3));
    set("received", c.received ?? "–");
    set("processed", c.processed ?? "–");
    set("commands_sent", c.commands_sent ?? "–");
    set("rejected", this.counters ? rejected : "–");
    set("duplicates", c.duplicates ?? "–");
    set("meas", this.meas);
    this.card.dataset.meas = String(this.meas);
    const st = this.last.status;
    this.badge.className = `badge ${st || "unknown"}`;
    this.badge.textContent = `plant ${st || "status unknown"}`;
    this.age.textContent = this.last.stateAt === null ? "no state yet" :
      `state ${fmt(now - this.last.stateAt, 1)} s ago`;
    if (this.counters) {
      this.counterBox.replaceChildren(...Object.keys(c).sort().map((k) => {
        const bad = c[k] > 0 && /^(rejected_|publish_failed|echo_refused|commands_not_applied)/.test(k);
        return el("div", bad ? { class: "nonzero-bad" } : {}, el("span", {}, k), el("span", {}, String(c[k])));
      }));
    }
    const before = now - dash.windowS;
    for (const ch of [this.pos, this.cmd, this.ti, this.delay]) ch.redraw(before);
    for (const k of ["position", "estimate", "reference"]) {
      const a = this.series[k];
      let n = 0;
      while (n < a.length && a[n][0] < before) ++n;
      if (n) a.splice(0, n);
    }
  }
}

function plant(id) {
  let p = dash.plants.get(id);
  if (!p) {
    p = new Plant(id);
    dash.plants.set(id, p);
  }
  return p;
}

// ---------------------------------------------------------------------------------------------
// Servers: status (retained) and counters.

function server(sid) {
  let s = dash.servers.get(sid);
  if (!s) {
    s = { status: null, counters: null, countersAt: null };
    dash.servers.set(sid, s);
  }
  return s;
}

function renderServers(now) {
  const box = document.getElementById("servers");
  if (dash.servers.size === 0) return;
  box.replaceChildren(...[...dash.servers.entries()].sort().map(([sid, s]) => {
    const st = s.status ? s.status.state : null;
    const div = el("div", { class: "server", id: `server-${sid}` },
      el("b", {}, sid), " ", el("span", { class: `badge ${st || "unknown"}` }, st || "unknown"));
    if (s.status && s.status.version) div.append(el("div", { class: "muted" }, `version ${s.status.version}`));
    if (s.status && Array.isArray(s.status.plants)) {
      div.append(el("div", {}, `plants: ${s.status.plants.join(", ") || "none"}`));
    }
    if (s.counters && s.counters.server) {
      const c = s.counters.server;
      div.append(el("div", { class: "muted" }, `counters ${fmt(now - s.countersAt, 0)} s ago`));
      div.append(el("div", { class: "counters" }, ...Object.keys(c).sort().map((k) =>
        el("div", {}, el("span", {}, k), el("span", {}, String(c[k]))))));
    }
    return div;
  }));
}

// ---------------------------------------------------------------------------------------------
// Messages.

function onMessage(topic, payload) {
  dash.messages += 1;
  const t = nowS();
  const p = dash.prefix + "/";
  if (!topic.startsWith(p)) return;
  const parts = topic.slice(p.length).split("/");
  let msg = null;
  if (payload.length > 0) {
    try {
      msg = JSON.parse(new TextDecoder().decode(payload));
    } catch (e) {
      dash.ignored += 1; // not JSON: the server counts it, the dashboard only skips it
      return;
    }
    if (msg === null || typeof msg !== "object" || msg.v !== 1) {
      dash.ignored += 1;
      return;
    }
  }
  let used = true;
  if (parts.length === 3 && parts[0] === "plant" && ID_RE.test(parts[1])) {
    const [, id, kind] = parts;
    if (kind === "target") used = plant(id).onTarget(msg, t);
    else if (msg === null) used = false;
    else if (kind === "meas") used = plant(id).onMeas(msg, t);
    else if (kind === "cmd") used = plant(id).onCmd(msg, t);
    else if (kind === "state") used = plant(id).onState(msg, t);
    else if (kind === "status") plant(id).onStatus(msg);
    else used = false;
  } else if (parts.length === 3 && parts[0] === "server" && ID_RE.test(parts[1])) {
    const s = server(parts[1]);
    if (parts[2] === "status") s.status = msg;
    else if (parts[2] === "counters" && msg) { s.counters = msg; s.countersAt = t; }
    else used = false;
  } else {
    used = false;
  }
  if (!used) dash.ignored += 1;
}

function setConn(state, detail) {
  const b = document.getElementById("conn-state");
  b.className = `badge ${state}`;
  b.textContent = state;
  document.getElementById("conn-detail").textContent = detail || "";
}

// MQTT 5 options with a random client id and the user name and password of two input fields
// (anonymous when the user name is empty).
function clientOptions(idPrefix, reconnectPeriod, userField, passwordField) {
  const opts = {
    protocolVersion: 5,
    clientId: `${idPrefix}-${Math.random().toString(16).slice(2, 10)}`,
    reconnectPeriod,
    connectTimeout: 5000,
    clean: true,
  };
  const user = document.getElementById(userField).value;
  if (user) {
    opts.username = user;
    opts.password = document.getElementById(passwordField).value;
  }
  return opts;
}

function connect() {
  const url = document.getElementById("broker-url").value.trim();
  const prefix = document.getElementById("prefix").value.trim();
  // A refused setting leaves the current connection as it is (its badge too).
  const refuse = (detail) => {
    if (dash.client) document.getElementById("conn-detail").textContent = detail;
    else setConn("error", detail);
  };
  if (!/^wss?:\/\/[^\s]+$/.test(url)) return refuse(`broker: "${url}" is not a ws:// or wss:// URL`);
  if (!PREFIX_RE.test(prefix)) {
    return refuse(`prefix: "${prefix}" is not levels of [A-Za-z0-9_.-] separated by /`);
  }
  if (dash.client) dash.client.end(true);
  dash.prefix = prefix;
  const user = document.getElementById("view-user").value;
  setConn("connecting", url);
  const client = mqtt.connect(url, clientOptions("aemc-dashboard", 1000, "view-user", "view-password"));
  dash.client = client;
  client.on("connect", () => {
    setConn("connected", `${url} as ${user || "anonymous"}`);
    const filters = ["meas", "cmd", "state", "target", "status"].map((k) => `${prefix}/plant/+/${k}`);
    filters.push(`${prefix}/server/+/status`, `${prefix}/server/+/counters`);
    client.subscribe(filters, { qos: 1 }, (err, granted) => {
      const refused = (granted || []).filter((g) => g.qos >= 128).map((g) => g.topic);
      if (err) setConn("error", `subscribe: ${err.message}`);
      else if (refused.length) setConn("connected", `${url}; not allowed to read ${refused.join(", ")}`);
    });
  });
  client.on("reconnect", () => setConn("connecting", `${url} (reconnecting)`));
  client.on("close", () => { if (dash.client === client) setConn("connecting", `${url} (connection closed)`); });
  client.on("error", (e) => setConn("error", `${url}: ${e.message}`));
  client.on("message", onMessage);
}

// ---------------------------------------------------------------------------------------------
// The target form: one QoS 1 retained publish on a connection of its own, made with the
// operator's credentials and closed after the broker's answer (PUBACK), so the viewer's
// connection needs no write access.

function targetResult(ok, text) {
  const r = document.getElementById("target-result");
  r.className = ok ? "ok" : "bad";
  r.textContent = text;
}

function publishTarget(ev) {
  ev.preventDefault();
  const id = document.getElementById("target-plant").value;
  const rText = document.getElementById("target-r").value.trim();
  const mode = document.getElementById("target-mode").value;
  const r = Number(rText);
  if (!ID_RE.test(id || "")) return targetResult(false, "plant: none selected (no plant seen yet)");
  if (rText === "" || !Number.isFinite(r)) return targetResult(false, `r: "${rText}" is not a finite number`);
  if (mode !== "position" && mode !== "velocity") return targetResult(false, `mode: "${mode}" unknown`);
  const payload = { v: 1, r };
  if (mode === "velocity") payload.mode = mode;
  const text = JSON.stringify(payload);
  const url = document.getElementById("broker-url").value.trim();
  const user = document.getElementById("target-user").value;
  const topic = `${dash.prefix}/plant/${id}/target`;
  const button = document.getElementById("target-button");
  button.disabled = true;
  targetResult(true, `publishing ${text} to ${topic}...`);
  const op = mqtt.connect(url, clientOptions("aemc-dashboard-op", 0, "target-user", "target-password"));
  let done = false;
  const finish = (ok, detail) => {
    if (done) return;
    done = true;
    clearTimeout(timer);
    dash.lastTarget = { plant: id, payload, ok, detail };
    targetResult(ok, detail);
    button.disabled = false;
    op.end(true);
  };
  const timer = setTimeout(() => finish(false, `no answer from ${url} in 8 s`), 8000);
  op.on("error", (e) => finish(false, `refused as "${user || "anonymous"}": ${e.message}`));
  op.on("close", () => finish(false, `connection closed before the broker acknowledged`));
  op.on("connect", () => {
    op.publish(topic, text, { qos: 1, retain: true }, (err) => {
      if (err) finish(false, `refused as "${user || "anonymous"}": ${err.message}`);
      else finish(true, `target ${text} acknowledged by the broker (${topic})`);
    });
  });
}

// ---------------------------------------------------------------------------------------------

function init() {
  const w = Number(params.get("window") || 120);
  dash.windowS = Number.isFinite(w) && w >= 5 ? w : 120;
  document.getElementById("broker-url").value =
    params.get("broker") || `ws://${window.location.hostname || "127.0.0.1"}:9001`;
  document.getElementById("prefix").value = params.get("prefix") || "aemc/v1";
  document.getElementById("connect-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    connect();
  });
  document.getElementById("target-form").addEventListener("submit", publishTarget);
  setInterval(() => {
    const now = nowS();
    for (const p of dash.plants.values()) p.render(now);
    renderServers(now);
    document.getElementById("msg-count").textContent =
      `${dash.messages} messages, ${dash.ignored} ignored (not v1 JSON or not for the page)`;
  }, 250);
  connect();
}

init();
