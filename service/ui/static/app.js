// skycast dashboard: a client of the public HTTP API only (the same routes users call).
// Every URL is relative to the page, so the page works under a reverse-proxy prefix.
"use strict";

(function () {
  const API = new URL("../", window.location.href); // the page is <prefix>/ui/
  const TOKEN_KEY = "skycast.token";
  // Okabe-Ito, a colour-blind-safe palette; markers differ too, so colour is never alone.
  const PALETTE = ["#0072B2", "#E69F00", "#009E73", "#D55E00", "#CC79A7", "#56B4E9", "#000000", "#F0E442"];
  const SYMBOLS = ["circle", "square", "diamond", "triangle-up", "cross", "x", "star", "pentagon"];
  const PAGE = 10;
  const PLOT_CONFIG = { responsive: true, displaylogo: false };

  const $ = (sel, root) => (root || document).querySelector(sel);
  const el = (tag, attrs, ...children) => {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v === null || v === undefined || v === false) continue;
      if (k === "text") node.textContent = v;
      else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
      else node.setAttribute(k, v === true ? "" : v);
    }
    for (const c of children) node.append(c);
    return node;
  };
  const fmt = (x, digits) => (x === null || x === undefined ? "–" : Number(x).toFixed(digits === undefined ? 3 : digits));
  const colour = (g) => PALETTE[g % PALETTE.length];
  const symbol = (g) => SYMBOLS[g % SYMBOLS.length];
  const when = (iso) => (iso ? iso.replace("T", " ").replace(/\.\d+/, "").replace(/(\+00:00|Z)$/, "") : "");

  // ---------------------------------------------------------------- API and token
  class ApiError extends Error {
    constructor(status, body) {
      super((body && body.detail) || `HTTP ${status}`);
      this.status = status;
      this.body = body || {};
    }
  }

  let tokenPrompt = null; // one pending prompt, shared by every request that got a 401

  function token() {
    return window.sessionStorage.getItem(TOKEN_KEY);
  }

  function askToken(message) {
    if (tokenPrompt) return tokenPrompt;
    const dialog = $("#token-dialog");
    $("#token-error").textContent = message || "";
    $("#token-input").value = "";
    tokenPrompt = new Promise((resolve) => {
      const form = $("#token-form");
      const done = (ev) => {
        ev.preventDefault();
        const value = $("#token-input").value.trim();
        if (!value) return;
        window.sessionStorage.setItem(TOKEN_KEY, value);
        form.removeEventListener("submit", done);
        dialog.close();
        tokenPrompt = null;
        $("#forget-token").hidden = false;
        resolve();
      };
      form.addEventListener("submit", done);
    });
    dialog.addEventListener("cancel", (ev) => ev.preventDefault(), { once: true });
    if (!dialog.open) dialog.showModal();
    return tokenPrompt;
  }

  // fetch with the bearer token; a 401 asks for the token (showing the API's message) and retries.
  async function request(path, options) {
    for (;;) {
      const opts = Object.assign({}, options || {});
      const headers = Object.assign({}, opts.headers || {});
      const t = token();
      if (t) headers.Authorization = `Bearer ${t}`;
      opts.headers = headers;
      const response = await fetch(new URL(path, API), opts);
      if (response.status !== 401) return response;
      const body = await response.json().catch(() => ({}));
      if (t) window.sessionStorage.removeItem(TOKEN_KEY);
      await askToken(`${body.detail || "unauthorized"} (HTTP 401)`);
    }
  }

  async function api(path, options) {
    const response = await request(path, options);
    const type = response.headers.get("content-type") || "";
    const body = type.includes("json") ? await response.json() : await response.text();
    if (!response.ok) throw new ApiError(response.status, typeof body === "object" ? body : { detail: body });
    return body;
  }

  // A WebSocket to a public route.  Browsers cannot set headers on a WebSocket, so the
  // token goes as a subprotocol ("skycast.bearer.<base64url>"), never in the URL.
  function openSocket(path) {
    const url = new URL(path, API);
    url.protocol = url.protocol === "https:" ? "wss:" : "ws:";
    const protocols = ["skycast"];
    const t = token();
    if (t) {
      const b64 = btoa(String.fromCharCode(...new TextEncoder().encode(t)));
      protocols.push(`skycast.bearer.${b64.replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "")}`);
    }
    return new WebSocket(url, protocols);
  }

  function showBanner(message) {
    const banner = $("#banner");
    banner.textContent = message || "";
    banner.hidden = !message;
  }

  // ---------------------------------------------------------------- drawing
  function niceLength(span) {
    const target = span / 5;
    const p = Math.pow(10, Math.floor(Math.log10(Math.max(target, 1e-9))));
    for (const m of [5, 2, 1]) if (m * p <= target) return m * p;
    return p;
  }

  function pointText(label, p, ll) {
    let text = `${label}: east ${fmt(p[0], 1)} m, north ${fmt(p[1], 1)} m`;
    if (ll) text += `<br>lat ${fmt(ll[0], 7)}°, lon ${fmt(ll[1], 7)}°`;
    return text;
  }

  // Users as {group, name, points: [[e, n], ...], slots: [n, ...], fixed}
  function userTraces(groups, users) {
    const traces = [];
    groups.forEach((name, g) => {
      const mine = users.filter((u) => u.group === g);
      const fixed = mine.filter((u) => u.fixed);
      let legend = true;
      if (fixed.length) {
        traces.push({
          type: "scatter", mode: "markers", name: `${name} users`, legendgroup: name,
          x: fixed.map((u) => u.points[0][0]), y: fixed.map((u) => u.points[0][1]),
          marker: { color: colour(g), symbol: symbol(g), size: 10, line: { color: "#fff", width: 1 } },
          text: fixed.map((u) => pointText(`${name} ${u.name}`, u.points[0])), hoverinfo: "text",
          meta: { kind: "users", group: name, users: fixed.map((u) => u.name) },
        });
        legend = false;
      }
      for (const u of mine.filter((v) => !v.fixed)) {
        traces.push({
          type: "scatter", mode: "lines+markers", name: `${name} users`, legendgroup: name, showlegend: legend,
          x: u.points.map((p) => p[0]), y: u.points.map((p) => p[1]),
          line: { color: colour(g), width: 1.5, dash: "dot" },
          marker: { color: colour(g), symbol: symbol(g), size: u.points.map((_, i) => (i === u.points.length - 1 ? 11 : 6)) },
          text: u.points.map((p, i) => pointText(`${name} ${u.name}, slot ${u.slots[i]}`, p)), hoverinfo: "text",
          meta: { kind: "users", group: name, users: [u.name] },
        });
        legend = false;
      }
    });
    return traces;
  }

  function airspaceParts(airspace) {
    // Issue 9's result field: {"boundary_m", "no_fly": [{"name","polygon_m"}|{"name","center_m","radius_m"}], "margin_m"}
    const traces = [];
    const shapes = [];
    if (!airspace) return { traces, shapes };
    const closed = (poly) => poly.concat([poly[0]]);
    if (airspace.boundary_m && airspace.boundary_m.length) {
      const b = closed(airspace.boundary_m);
      traces.push({
        type: "scatter", mode: "lines", name: "airspace boundary", x: b.map((p) => p[0]), y: b.map((p) => p[1]),
        line: { color: "#57606a", width: 2, dash: "dash" }, hoverinfo: "name", meta: { kind: "boundary" },
      });
    }
    (airspace.no_fly || []).forEach((zone, i) => {
      const name = zone.name || `no-fly ${i + 1}`;
      if (zone.polygon_m) {
        const p = closed(zone.polygon_m);
        traces.push({
          type: "scatter", mode: "lines", fill: "toself", name: `no-fly: ${name}`, x: p.map((q) => q[0]), y: p.map((q) => q[1]),
          line: { color: "#b3261e", width: 1.5 }, fillcolor: "rgba(179,38,30,0.18)", hoverinfo: "name", meta: { kind: "no_fly" },
        });
      } else if (zone.center_m && zone.radius_m) {
        const [cx, cy] = zone.center_m;
        const r = zone.radius_m;
        shapes.push({
          type: "circle", xref: "x", yref: "y", x0: cx - r, x1: cx + r, y0: cy - r, y1: cy + r,
          line: { color: "#b3261e", width: 1.5 }, fillcolor: "rgba(179,38,30,0.18)", layer: "below",
        });
        traces.push({
          type: "scatter", mode: "text", name: `no-fly: ${name}`, x: [cx], y: [cy], text: [name],
          textfont: { color: "#b3261e" }, hovertext: [`no-fly ${name}: radius ${fmt(r, 1)} m`], hoverinfo: "text",
          meta: { kind: "no_fly" },
        });
      }
    });
    return { traces, shapes };
  }

  // The map in the local east-north frame: equal scale, grid, scale bar and north arrow.
  function drawMap(div, spec) {
    const traces = [];
    const { traces: zoneTraces, shapes } = airspaceParts(spec.airspace);
    traces.push(...zoneTraces);
    traces.push(...userTraces(spec.groups, spec.users));
    const q = spec.points;
    const labels = q.map((_, n) => `q${n}`);
    traces.push({
      type: "scatter", mode: "lines+markers+text", name: "breaking points (flight order)",
      x: q.map((p) => p[0]), y: q.map((p) => p[1]), text: labels, textposition: "top center",
      textfont: { size: 12, color: "#1b1f24" },
      line: { color: "#1b1f24", width: 2.5 }, marker: { color: "#1b1f24", size: 7 },
      hovertext: q.map((p, n) => pointText(`q${n}`, p, spec.latlon && spec.latlon[n])), hoverinfo: "text",
      meta: { kind: "route", count: q.length },
    });
    if (spec.pending && q.length) {
      const last = q[q.length - 1];
      traces.push({
        type: "scatter", mode: "lines", name: "to the end (not yet decided)", x: [last[0], spec.end[0]], y: [last[1], spec.end[1]],
        line: { color: "#8c959f", width: 1, dash: "dot" }, hoverinfo: "skip", meta: { kind: "pending" },
      });
    }
    traces.push({
      type: "scatter", mode: "markers", name: "start", x: [spec.start[0]], y: [spec.start[1]],
      marker: { symbol: "triangle-up", size: 15, color: "#009E73", line: { color: "#1b1f24", width: 1.5 } },
      hovertext: [pointText("start q0", spec.start)], hoverinfo: "text", meta: { kind: "start" },
    });
    traces.push({
      type: "scatter", mode: "markers", name: "end", x: [spec.end[0]], y: [spec.end[1]],
      marker: { symbol: "square", size: 13, color: "#D55E00", line: { color: "#1b1f24", width: 1.5 } },
      hovertext: [pointText("end qN", spec.end)], hoverinfo: "text", meta: { kind: "end" },
    });
    if (spec.planned && spec.planned.length > 1) {
      // Issue 21: the planned trajectory (the slot answers' samples), beside the chords.
      traces.push({
        type: "scatter", mode: "lines", name: "planned trajectory", x: spec.planned.map((p) => p[0]),
        y: spec.planned.map((p) => p[1]), line: { color: "#0072B2", width: 2, dash: "dash" },
        hoverinfo: "skip", meta: { kind: "planned_trajectory" },
      });
    }
    if (spec.vehicle && spec.vehicle.trail.length) {
      const t = spec.vehicle.trail;
      const now = t[t.length - 1];
      traces.push({
        type: "scatter", mode: "lines", name: "vehicle trail", x: t.map((p) => p[0]), y: t.map((p) => p[1]),
        line: { color: "#CC79A7", width: 2 }, hoverinfo: "skip", meta: { kind: "vehicle_trail" },
      });
      traces.push({
        type: "scatter", mode: "markers", name: `vehicle ${spec.vehicle.name}`, x: [now[0]], y: [now[1]],
        marker: { symbol: "star", size: 18, color: "#CC79A7", line: { color: "#1b1f24", width: 1 } },
        hovertext: [pointText(`vehicle ${spec.vehicle.name}`, now)], hoverinfo: "text", meta: { kind: "vehicle" },
      });
    }
    // Scale bar and north arrow.
    const xs = traces.flatMap((t) => t.x || []).concat(shapes.flatMap((s) => [s.x0, s.x1]));
    const ys = traces.flatMap((t) => t.y || []).concat(shapes.flatMap((s) => [s.y0, s.y1]));
    const xmin = Math.min(...xs);
    const xmax = Math.max(...xs);
    const ymin = Math.min(...ys);
    const ymax = Math.max(...ys);
    const pad = 0.08 * Math.max(xmax - xmin, ymax - ymin, 10);
    const bar = niceLength(xmax - xmin + 2 * pad);
    const barY = ymin - 0.6 * pad;
    shapes.push({ type: "line", xref: "x", yref: "y", x0: xmin, x1: xmin + bar, y0: barY, y1: barY, line: { color: "#1b1f24", width: 4 } });
    const annotations = [
      { xref: "x", yref: "y", x: xmin + bar / 2, y: barY, text: `${bar} m`, showarrow: false, yanchor: "bottom", yshift: 4 },
      { xref: "paper", yref: "paper", x: 0.985, y: 0.9, ax: 0, ay: 42, text: "", showarrow: true, arrowhead: 2, arrowsize: 1.4, arrowwidth: 2.5 },
      { xref: "paper", yref: "paper", x: 0.985, y: 0.9, text: "<b>N</b>", showarrow: false, yanchor: "bottom", font: { size: 15 } },
    ];
    const layout = {
      margin: { l: 60, r: 16, t: 30, b: 40 },
      title: { text: spec.title || "", font: { size: 14 } },
      xaxis: { title: { text: "east (m)" }, showgrid: true, gridcolor: "#e4e8ec", zeroline: false,
        range: [xmin - pad, xmax + pad] },
      yaxis: { title: { text: "north (m)" }, showgrid: true, gridcolor: "#e4e8ec", zeroline: false,
        scaleanchor: "x", scaleratio: 1, range: [ymin - 1.4 * pad, ymax + pad] },
      shapes, annotations,
      legend: { orientation: "h", x: 0, y: -0.24, yanchor: "top", font: { size: 11 } },
      hovermode: "closest", plot_bgcolor: "#fff",
    };
    return Plotly.react(div, traces, layout, PLOT_CONFIG);
  }

  // Per-slot charts: rate per group with its minimum, stacked power up to P_max, cumulative total.
  function drawCharts(prefix, spec) {
    const N = spec.slots;
    const slots = spec.rates.map((_, i) => i + 1);
    const xaxis = { title: { text: `slot n (τ = ${fmt(spec.slotDuration, 2)} s)` }, range: [0.5, N + 0.5], dtick: N > 20 ? undefined : 1, showgrid: true, gridcolor: "#eef1f4" };
    const base = (title, ytitle) => ({
      margin: { l: 58, r: 12, t: 34, b: 44 }, title: { text: title, font: { size: 13 }, x: 0.01, xanchor: "left" }, xaxis,
      yaxis: { title: { text: ytitle }, rangemode: "tozero", showgrid: true, gridcolor: "#eef1f4" },
      legend: { orientation: "h", x: 1, xanchor: "right", y: 1.0, yanchor: "bottom", font: { size: 10 } }, showlegend: true,
    });
    const rate = [];
    spec.groups.forEach((name, g) => {
      rate.push({
        type: "scatter", mode: "lines+markers", name, legendgroup: name, x: slots, y: spec.rates.map((r) => r[g]),
        line: { color: colour(g) }, marker: { color: colour(g), symbol: symbol(g) }, meta: { kind: "rate", group: name },
        hovertemplate: `${name} slot %{x}: %{y:.3f} bit/s/Hz<extra></extra>`,
      });
      if (spec.minRates) {
        rate.push({
          type: "scatter", mode: "lines", name: `${name} min`, legendgroup: name, showlegend: false,
          x: [0.5, N + 0.5], y: [spec.minRates[g], spec.minRates[g]], line: { color: colour(g), dash: "dash", width: 1 },
          meta: { kind: "min_rate", group: name }, hovertemplate: `${name} minimum: %{y:.3f} bit/s/Hz<extra></extra>`,
        });
      }
    });
    const power = spec.groups.map((name, g) => ({
      type: "bar", name, x: slots, y: spec.powers.map((p) => p[g]), marker: { color: colour(g) },
      meta: { kind: "power", group: name }, hovertemplate: `${name} slot %{x}: %{y:.3f} W<extra></extra>`,
    }));
    if (spec.pmax) {
      power.push({
        type: "scatter", mode: "lines", name: "P_max", x: [0.5, N + 0.5], y: [spec.pmax, spec.pmax],
        line: { color: "#1b1f24", dash: "dash", width: 1.5 }, meta: { kind: "pmax" },
        hovertemplate: "P_max: %{y:.3f} W<extra></extra>",
      });
    }
    let sum = 0;
    const cumulative = spec.rates.map((r) => (sum += r.reduce((a, b) => a + b, 0)));
    const total = [{
      type: "scatter", mode: "lines+markers", name: "total rate (cumulative)", x: slots, y: cumulative,
      line: { color: "#0072B2", width: 2.5 }, meta: { kind: "total" },
      hovertemplate: "after slot %{x}: %{y:.3f} bit/s/Hz<extra></extra>",
    }];
    if (spec.upperBound !== null && spec.upperBound !== undefined) {
      total.push({
        type: "scatter", mode: "lines", name: "certified upper bound of the total", x: [0.5, N + 0.5], y: [spec.upperBound, spec.upperBound],
        line: { color: "#D55E00", dash: "dash", width: 1.5 }, meta: { kind: "upper_bound" },
        hovertemplate: "upper bound: %{y:.4f} bit/s/Hz<extra></extra>",
      });
    }
    const powerLayout = base("Power per group (stacked)", "power (W)");
    powerLayout.barmode = "stack";
    if (spec.pmax) powerLayout.yaxis.range = [0, spec.pmax * 1.08];
    return Promise.all([
      Plotly.react(`${prefix}-rate`, rate, base("Rate per group (dashed: minimum)", "rate (bit/s/Hz)"), PLOT_CONFIG),
      Plotly.react(`${prefix}-power`, power, powerLayout, PLOT_CONFIG),
      Plotly.react(`${prefix}-total`, total, base("Total rate", "total rate (bit/s/Hz)"), PLOT_CONFIG),
    ]);
  }

  function facts(dl, pairs) {
    dl.replaceChildren(...pairs.map(([k, v]) => el("div", {}, el("dt", { text: k }), el("dd", { text: String(v) }))));
  }

  // ---------------------------------------------------------------- plans
  let plansOffset = 0;

  async function showPlans() {
    const page = await api(`v1/plans?limit=${PAGE}&offset=${plansOffset}`);
    const body = $("#plans-table tbody");
    body.replaceChildren(...page.items.map((p) => {
      const link = el("a", { href: `#/plans/${p.id}`, text: when(p.created_at) });
      return el("tr", {}, el("td", {}, link), el("td", { text: p.method }), el("td", { text: p.status }),
        el("td", { class: "num", text: p.slots }), el("td", { text: p.groups.join(", ") }),
        el("td", { class: "num", text: fmt(p.total_rate_bps_hz) }), el("td", { class: "num", text: fmt(p.solve_time_s, 3) }));
    }));
    if (!page.items.length) body.append(el("tr", {}, el("td", { colspan: 7, text: "No plans yet: submit one under New plan." })));
    $("#plans-range").textContent = page.total ? `${page.offset + 1}–${page.offset + page.items.length} of ${page.total}` : "";
    $("#plans-prev").disabled = page.offset === 0;
    $("#plans-next").disabled = page.next_offset === null;
  }

  function planUsers(request) {
    const users = [];
    request.groups.forEach((group, g) => {
      group.users.forEach((u, i) => {
        const name = u.name || `user ${i + 1}`;
        if (u.track_m) users.push({ group: g, name, points: u.track_m, slots: u.track_m.map((_, n) => n + 1), fixed: false });
        else users.push({ group: g, name, points: [u.position_m], slots: [null], fixed: true });
      });
    });
    return users;
  }

  // Lat/lon of each breaking point from the mission route (the bridge does the geodesy):
  // waypoints in order, consecutive coincident breaking points share one waypoint.
  function latlonOf(points, items) {
    const waypoints = items.filter((it) => it.command === 16 && it.seq > 0); // seq 0: home
    const out = [];
    let w = -1;
    points.forEach((p, n) => {
      const prev = points[n - 1];
      if (n === 0 || Math.hypot(p[0] - prev[0], p[1] - prev[1]) >= 0.05) w += 1;
      const it = waypoints[w];
      out.push(it ? [it.x / 1e7, it.y / 1e7] : null);
    });
    return w === waypoints.length - 1 ? out : null;
  }

  let currentPlan = null;

  function origin() {
    const form = $("#origin-form");
    if (!form.reportValidity()) return null;
    const f = new FormData(form);
    return { lat: f.get("lat"), lon: f.get("lon"), alt: f.get("alt") };
  }

  async function drawPlan(latlon) {
    const { plan, request } = currentPlan;
    await drawMap($("#plan-map"), {
      points: plan.breaking_points_m, start: request.uav.start_m, end: request.uav.end_m,
      groups: plan.groups, users: planUsers(request), airspace: plan.airspace || request.airspace,
      latlon, title: `${plan.method} plan, ${plan.power_w.length} slots`,
    });
  }

  async function showPlan(id) {
    const [plan, request] = await Promise.all([api(`v1/plans/${id}`), api(`v1/plans/${id}/request`)]);
    currentPlan = { plan, request };
    $("#plan-title").textContent = `Plan ${id}`;
    const last = plan.iterations.length ? plan.iterations.length - 1 : 0;
    const pairs = [
      ["method", plan.method], ["status", plan.status], ["solve time", `${fmt(plan.solve_time_s, 3)} s`],
      ["iterations", last], ["total rate", `${fmt(plan.total_rate_bps_hz)} bit/s/Hz`],
      ["upper bound", plan.upper_bound_bps_hz === null ? "–" : `${fmt(plan.upper_bound_bps_hz, 4)} bit/s/Hz`],
      ["slots", `${plan.power_w.length} × ${fmt(plan.slot_duration_s, 3)} s`], ["altitude", `${fmt(plan.altitude_m, 1)} m`],
      ["created", when(plan.created_at)],
    ];
    if (plan.airspace_clearance_m !== undefined && plan.airspace_clearance_m !== null) {
      pairs.push(["airspace clearance", `${fmt(plan.airspace_clearance_m, 2)} m`]);
    }
    facts($("#plan-facts"), pairs);
    await drawPlan(null);
    await drawCharts("plan", {
      groups: plan.groups, slots: plan.power_w.length, rates: plan.rates_bps_hz, powers: plan.power_w,
      minRates: request.groups.map((g) => g.min_rate_bps_hz), pmax: request.uav.max_power_w,
      upperBound: plan.upper_bound_bps_hz, slotDuration: plan.slot_duration_s,
    });
  }

  async function download(format, ext) {
    const o = origin();
    if (!o || !currentPlan) return;
    const q = new URLSearchParams({ format, lat: o.lat, lon: o.lon, alt: o.alt });
    try {
      const response = await request(`v1/plans/${currentPlan.plan.id}/mission?${q}`);
      if (!response.ok) throw new ApiError(response.status, await response.json());
      const blob = await response.blob();
      const a = el("a", { href: URL.createObjectURL(blob), download: `skycast-${currentPlan.plan.id}.${ext}` });
      document.body.append(a);
      a.click();
      a.remove();
      showBanner("");
    } catch (err) {
      showBanner(`download failed: ${err.message}`);
    }
  }

  // ---------------------------------------------------------------- the plan form
  // Where a dotted field path (groups[0].users[1].track_m) starts in the JSON text: line numbers.
  function fieldLines(text) {
    const lines = new Map();
    let i = 0;
    const lineAt = (pos) => text.slice(0, pos).split("\n").length;
    const ws = () => { while (i < text.length && /\s/.test(text[i])) i += 1; };
    const str = () => { const s = i; i += 1; while (i < text.length && text[i] !== '"') i += text[i] === "\\" ? 2 : 1; i += 1; return JSON.parse(text.slice(s, i)); };
    function value(path, at) {
      ws();
      if (!lines.has(path)) lines.set(path, lineAt(at === undefined ? i : at));
      const c = text[i];
      if (c === "{") {
        i += 1; ws();
        while (text[i] !== "}") {
          ws(); const keyAt = i; const key = str(); ws(); i += 1; // ':'
          value(path ? `${path}.${key}` : key, keyAt); ws();
          if (text[i] === ",") i += 1; ws();
        }
        i += 1;
      } else if (c === "[") {
        i += 1; ws(); let n = 0;
        while (text[i] !== "]") { value(`${path}[${n}]`); n += 1; ws(); if (text[i] === ",") i += 1; ws(); }
        i += 1;
      } else if (c === '"') str();
      else { while (i < text.length && /[^,\]}\s]/.test(text[i])) i += 1; }
    }
    try { JSON.parse(text); value(""); } catch (e) { /* invalid JSON: no line map */ }
    return lines;
  }

  function lineOf(text, field) {
    const lines = fieldLines(text);
    let path = field || "";
    while (path) {
      if (lines.has(path)) return lines.get(path);
      path = path.replace(/(\.[^.[\]]+|\[\d+\])$/, "");
      if (path === field) break;
    }
    return null;
  }

  function clearFormErrors() {
    document.querySelectorAll(".field-error").forEach((n) => n.remove());
    $("#form-errors").replaceChildren();
    $("#editor").removeAttribute("aria-invalid");
  }

  function placeMarkers() {
    const editor = $("#editor");
    const style = getComputedStyle(editor);
    const lh = parseFloat(style.lineHeight);
    const top = parseFloat(style.paddingTop) + editor.offsetTop;
    document.querySelectorAll(".field-error").forEach((m) => {
      const y = top + (Number(m.dataset.line) - 1) * lh - editor.scrollTop;
      m.style.top = `${y}px`;
      m.hidden = y < editor.offsetTop || y > editor.offsetTop + editor.clientHeight - lh;
    });
  }

  function showFormErrors(body) {
    clearFormErrors();
    const editor = $("#editor");
    const text = editor.value;
    const list = body.errors && body.errors.length ? body.errors : [{ field: body.field, message: body.detail }];
    const summary = $("#form-errors");
    editor.setAttribute("aria-invalid", "true");
    summary.append(el("p", { text: `HTTP 422 ${body.error || ""}: ${body.detail || ""}` }));
    if (body.infeasible) {
      const slots = (body.infeasible.slots || []).map((s) => `slot ${s.slot} (groups ${s.groups.join(", ")}: ${fmt(s.required_power_w)} W needed)`);
      summary.append(el("p", { text: `infeasible in ${slots.join("; ")}; the largest common minimum rate that is feasible: ${fmt(body.infeasible.max_common_min_rate_bps_hz)} bit/s/Hz` }));
    }
    let first = null;
    for (const e of list) {
      if (!e.field) continue;
      const line = lineOf(text, e.field);
      if (line === null) continue;
      first = first === null ? line : first;
      $("#editor-wrap").append(el("div", { class: "field-error", "data-field": e.field, "data-line": line, text: `← ${e.field}: ${e.message}` }));
    }
    placeMarkers();
    if (first !== null) {
      const start = text.split("\n").slice(0, first - 1).join("\n").length + (first > 1 ? 1 : 0);
      editor.focus();
      editor.setSelectionRange(start, start);
      editor.scrollTop = Math.max(0, (first - 4) * parseFloat(getComputedStyle(editor).lineHeight));
      placeMarkers();
    }
  }

  async function loadExample() {
    const response = await fetch(new URL("examples/paper.json", window.location.href));
    $("#editor").value = await response.text();
    clearFormErrors();
  }

  async function submitPlan(ev) {
    ev.preventDefault();
    clearFormErrors();
    const status = $("#form-status");
    let body;
    try {
      body = JSON.parse($("#editor").value);
    } catch (err) {
      $("#form-errors").append(el("p", { text: `not valid JSON: ${err.message}` }));
      return;
    }
    $("#submit-plan").disabled = true;
    status.textContent = "Solving…";
    try {
      const plan = await api("v1/plans", {
        method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
      });
      status.textContent = `Solved in ${fmt(plan.solve_time_s, 2)} s.`;
      window.location.hash = `#/plans/${plan.id}`;
    } catch (err) {
      status.textContent = "";
      if (err instanceof ApiError && err.status === 422) showFormErrors(err.body);
      else $("#form-errors").append(el("p", { text: err instanceof ApiError ? `HTTP ${err.status}: ${err.message}` : String(err) }));
    } finally {
      $("#submit-plan").disabled = false;
    }
  }

  // ---------------------------------------------------------------- live sessions
  let sessionsOffset = 0;
  let feed = null; // AbortController of the open session feed

  async function showSessions() {
    const page = await api(`v1/sessions?limit=${PAGE}&offset=${sessionsOffset}`);
    const body = $("#sessions-table tbody");
    body.replaceChildren(...page.items.map((s) => el("tr", {},
      el("td", {}, el("a", { href: `#/sessions/${s.id}`, text: when(s.created_at) })), el("td", { text: s.policy }),
      el("td", { class: "num", text: `${s.slot} / ${s.slots}` }), el("td", { text: s.groups.join(", ") }), el("td", { text: s.status }))));
    if (!page.items.length) body.append(el("tr", {}, el("td", { colspan: 5, text: "No active sessions: start one with POST /v1/sessions (or skycast demo)." })));
    $("#sessions-range").textContent = page.total ? `${page.offset + 1}–${page.offset + page.items.length} of ${page.total}` : "";
    $("#sessions-prev").disabled = page.offset === 0;
    $("#sessions-next").disabled = page.next_offset === null;
  }

  // Server-sent events read with fetch, so the token travels in the Authorization header.
  async function readEvents(path, signal, onEvent) {
    const response = await request(path, { headers: { Accept: "text/event-stream" }, signal });
    if (!response.ok) throw new ApiError(response.status, await response.json().catch(() => ({})));
    const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
    let buffer = "";
    for (;;) {
      const { value, done } = await reader.read();
      if (done) return;
      buffer += value;
      let cut;
      while ((cut = buffer.indexOf("\n\n")) >= 0) {
        const chunk = buffer.slice(0, cut);
        buffer = buffer.slice(cut + 2);
        let type = "message";
        const data = [];
        for (const line of chunk.split("\n")) {
          if (line.startsWith("event:")) type = line.slice(6).trim();
          else if (line.startsWith("data:")) data.push(line.slice(5).replace(/^ /, ""));
        }
        if (data.length) onEvent(type, JSON.parse(data.join("\n")));
      }
    }
  }

  function sessionUsers(groups, slotGroups) {
    // slotGroups[k] = the body's groups of slot k+1: [{name, users: [{name, position_m}]}]
    const byKey = new Map();
    slotGroups.forEach((gs, k) => {
      for (const group of gs || []) {
        const g = groups.indexOf(group.name);
        (group.users || []).forEach((u, i) => {
          const name = u.name || `user ${i + 1}`;
          const key = `${g}/${name}`;
          if (!byKey.has(key)) byKey.set(key, { group: g, name, points: [], slots: [], fixed: false });
          const entry = byKey.get(key);
          entry.points.push(u.position_m);
          entry.slots.push(k + 1);
        });
      }
    });
    // A user seen in one slot only is a point; the others are tracks, last marker = now.
    return [...byKey.values()].map((u) => Object.assign(u, { fixed: u.points.length === 1 }));
  }

  function flightFacts(view) {
    if (!view) return [];
    const targets = view.targets || [];
    const reached = targets.filter((t) => t.reached_at);
    const late = reached.length ? reached[reached.length - 1].late_s : null;
    const out = [["flight", `${view.state}${view.reason ? ` (${view.reason})` : ""}`], ["vehicle", view.vehicle],
      ["targets reached", `${reached.length} / ${targets.length}`]];
    if (late !== null && late !== undefined) out.push(["last target late", `${fmt(late, 2)} s`]);
    // Issue 21: the flown rate against the planned one, over the slots flown to their end.
    if (view.flown_rate_bps_hz !== null && view.flown_rate_bps_hz !== undefined) {
      out.push(["planned / flown rate", `${fmt(view.planned_rate_bps_hz)} / ${fmt(view.flown_rate_bps_hz)} bit/s/Hz`]);
      if (view.tracking_error_m) out.push(["tracking error", `RMS ${fmt(view.tracking_error_m.rms, 2)} m`]);
    }
    if (view.guidance) out.push(["guidance", view.guidance]);
    return out;
  }

  // Issue 21: one row per slot with its planned, path and flown rate (GET .../flight).
  function flownTable(table, view) {
    const rows = ((view && view.targets) || []).filter((t) => t.planned_rate_bps_hz !== undefined);
    table.hidden = rows.length === 0;
    const body = table.querySelector("tbody");
    body.replaceChildren(...rows.map((t) => {
      const tr = document.createElement("tr");
      tr.dataset.slot = String(t.slot);
      const cells = [t.slot, fmt(t.planned_rate_bps_hz), fmt(t.path_rate_bps_hz), fmt(t.flown_rate_bps_hz),
        t.tracking_error_m ? fmt(t.tracking_error_m.rms, 2) : "–", t.late_s === null || t.late_s === undefined ? "–" : fmt(t.late_s, 2)];
      for (const c of cells) {
        const td = document.createElement("td");
        td.textContent = c === null || c === undefined ? "–" : String(c);
        tr.append(td);
      }
      return tr;
    }));
  }

  async function showSession(id) {
    const state = { history: null, slotGroups: [], ended: null, flight: null, trail: [], socket: null, planned: [] };
    const redraw = async () => {
      const h = state.history;
      facts($("#session-facts"), [
        ["status", state.ended || h.status], ["policy", h.policy], ["slot", `${h.slot} / ${h.slots}`],
        ["total rate", `${fmt(h.total_rate_bps_hz)} bit/s/Hz`], ["slot length", `${fmt(h.slot_duration_s, 3)} s`],
        ["altitude", `${fmt(h.altitude_m, 1)} m`], ["created", when(h.created_at)], ...flightFacts(state.flight),
      ]);
      const vehicle = state.flight && state.trail.length ? { name: state.flight.vehicle, trail: state.trail } : null;
      await drawMap($("#session-map"), {
        points: h.breaking_points_m, start: h.start_m || h.breaking_points_m[0], end: h.end_m || h.breaking_points_m[0],
        groups: h.groups, users: sessionUsers(h.groups, state.slotGroups), airspace: h.airspace,
        pending: h.slot < h.slots && h.end_m, title: `session: ${h.slot} of ${h.slots} slots decided`, vehicle,
        planned: state.planned,
      });
      flownTable($("#session-flown"), state.flight);
      await drawCharts("session", {
        groups: h.groups, slots: h.slots, rates: h.rates_bps_hz, powers: h.power_w, minRates: h.min_rates_bps_hz,
        pmax: h.max_power_w, upperBound: null, slotDuration: h.slot_duration_s,
      });
    };
    $("#session-title").textContent = `Session ${id}`;
    const controller = new AbortController();
    feed = controller;
    let chain = Promise.resolve();
    let firstDrawn;
    const drawn = new Promise((resolve) => { firstDrawn = resolve; });
    const onEvent = (type, data) => {
      if (type === "session") {
        state.history = data;
        state.slotGroups = data.slot_groups || [];
        if (data.clock && !state.users) state.users = followUsers(id, controller.signal);
        // Issue 21 (kinematics): the decided slots' planned samples, in order.
        state.planned = [];
        for (const seg of data.trajectories || []) {
          const samples = seg.position_m || [];
          state.planned.push(...(state.planned.length ? samples.slice(1) : samples));
        }
      } else if (type === "decision" && state.history && data.slot === state.history.slot + 1) {
        const h = state.history;
        h.slot = data.slot;
        h.breaking_points_m.push(data.breaking_point_m);
        h.power_w.push(data.power_w);
        h.rates_bps_hz.push(data.rates_bps_hz);
        h.total_rate_bps_hz = data.total_rate_bps_hz;
        h.status = data.slot >= h.slots ? "complete" : "active";
        if (data.trajectory && data.trajectory.position_m) {
          // Issue 21 (kinematics): the slot's planned samples, both ends (drop the shared one).
          const samples = data.trajectory.position_m;
          state.planned.push(...(state.planned.length ? samples.slice(1) : samples));
        }
        state.slotGroups.push(data.groups || []);
      } else if (type === "end") {
        state.ended = data.status;
      } else if (type === "flight") {
        followFlight(data);
        return;
      } else return;
      chain = chain.then(redraw).then(firstDrawn); // in order, never two Plotly.react at once
    };
    // Issue 8's live flight: its state from GET .../flight, the vehicle from its telemetry.
    let refresh = null;
    const flightView = async () => {
      try {
        state.flight = await api(`v1/sessions/${id}/flight`);
      } catch (err) { /* the flight ended with the session: keep the last view */ }
    };
    const followFlight = (summary) => {
      if (state.socket || controller.signal.aborted) return;
      state.flight = Object.assign({ vehicle: summary.vehicle, state: summary.state, targets: [] }, state.flight || {});
      const socket = openSocket(`v1/vehicles/${encodeURIComponent(summary.vehicle)}/telemetry`);
      state.socket = socket;
      controller.signal.addEventListener("abort", () => socket.close());
      const later = () => {
        if (refresh) return;
        refresh = setTimeout(async () => {
          refresh = null;
          await flightView();
          if (state.history) chain = chain.then(redraw);
        }, 250);
      };
      socket.addEventListener("message", (ev) => {
        const msg = JSON.parse(ev.data);
        if (msg.type === "position" && msg.position_m) {
          const last = state.trail[state.trail.length - 1];
          if (!last || Math.hypot(last[0] - msg.position_m[0], last[1] - msg.position_m[1]) > 0.2) state.trail.push(msg.position_m);
          state.trail = state.trail.slice(-3000);
        }
        later();
      });
      socket.addEventListener("close", () => { state.socket = null; });
      later();
    };

    // Reconnect (bounded back-off) when the stream drops before the session ends.
    const follow = async () => {
      for (let attempt = 0; !controller.signal.aborted && !state.ended; attempt += 1) {
        try {
          await readEvents(`v1/sessions/${id}/events`, controller.signal, onEvent);
          attempt = 0;
        } catch (err) {
          if (controller.signal.aborted) return;
          if (err instanceof ApiError) { showBanner(`HTTP ${err.status}: ${err.message}`); firstDrawn(); return; }
          showBanner(`session feed interrupted (${err.message}); reconnecting…`);
        }
        if (!state.ended) await new Promise((r) => setTimeout(r, Math.min(5000, 500 * (attempt + 1))));
        else showBanner("");
      }
    };
    $("#session-feed").hidden = true;
    follow();
    await drawn; // the view is ready once the session is drawn; the feed goes on
  }

  // Issue 23: a wall session's users, their latest fixes and ages, and the MQTT feed's
  // state, from GET /v1/sessions/{id}/feed once a second (wall sessions only).
  function ageText(s) {
    if (s === null || s === undefined) return "never";
    return s < 120 ? `${fmt(s, 1)} s` : `${fmt(s / 60, 1)} min`;
  }

  async function followUsers(id, signal) {
    const box = $("#session-feed");
    while (!signal.aborted) {
      let view;
      try {
        view = await api(`v1/sessions/${id}/feed`);
      } catch (err) {
        if (err instanceof ApiError && err.status === 404) return; // ended
        view = null;
      }
      if (view && !signal.aborted) {
        box.hidden = false;
        const mqtt = view.feed.mqtt;
        const fresh = view.users.filter((u) => u.fresh).length;
        const state = $("#session-feed-state");
        state.textContent = `${fresh} of ${view.users.length} fresh · MQTT ${mqtt}` +
          (view.feed.last_error && mqtt !== "connected" ? ` (${view.feed.last_error})` : "") +
          (view.clock.next_deadline ? ` · slot ${view.clock.next_slot} at ${when(view.clock.next_deadline)}` : "");
        state.classList.toggle("down", mqtt === "reconnecting");
        $("#session-feed-table tbody").replaceChildren(...view.users.map((u) => el("tr", { class: u.fresh ? "" : "stale" },
          el("td", { text: u.user }), el("td", { text: u.group }), el("td", { text: u.source || "" }),
          el("td", { class: "num", text: ageText(u.age_s) }),
          el("td", { class: "num", text: u.accuracy_m === null ? "" : `${fmt(u.accuracy_m, 0)} m` }),
          el("td", { text: u.fresh ? "yes" : u.reason }))));
      }
      await new Promise((r) => setTimeout(r, 1000));
    }
  }

  // ---------------------------------------------------------------- vehicles
  let vehicleTimer = null;
  const trails = new Map(); // vehicle name -> [[e, n], ...] seen while the page is open
  let vehiclePlan = null; // {id, plan, request} of the plan last uploaded to the selected vehicle
  let selectedVehicle = null;

  function linkText(v) {
    if (!v.connected) return ["link-down", `no link${v.link_error ? `: ${v.link_error}` : ""}`];
    const age = v.heartbeat_age_s;
    if (age === null || age === undefined) return ["link-down", "no heartbeat yet"];
    return [age < 3 ? "link-ok" : "link-stale", `heartbeat ${fmt(age, 1)} s ago`];
  }

  function vehicleCard(v) {
    const [cls, link] = linkText(v);
    const up = v.last_upload;
    const pos = v.position;
    const rows = [
      ["link", el("span", { class: cls, text: link })],
      ["mode", v.mode || "–"], ["armed", v.armed === undefined ? "–" : v.armed ? "armed" : "disarmed"],
      ["system", v.system_status || "–"],
      ["mission item", v.current_item === null || v.current_item === undefined ? "–" : `${v.current_item}${v.mission_total ? ` of ${v.mission_total}` : ""}`],
      ["reached", v.reached_items ? `${v.reached_items.length} items` : "–"],
      ["last upload", up ? `${up.outcome}, ${up.items_sent} items, ${when(up.created_at)}` : "none"],
      ["position", pos ? `${fmt(pos.lat_deg, 7)}°, ${fmt(pos.lon_deg, 7)}°, ${fmt(pos.relative_alt_m, 1)} m above home` : "–"],
    ];
    // Issue 8 (live flight): the session that controls the vehicle, when the API reports it.
    const control = v.controlled_by || v.controlling_session || (v.flight && v.flight.session);
    if (control) rows.push(["controlled by", el("a", { href: `#/sessions/${control}`, text: `session ${control}` })]);
    const dl = el("dl");
    for (const [k, value] of rows) dl.append(el("dt", { text: k }), el("dd", { "data-field": k.replace(/ /g, "_") }, value));
    return el("article", { class: "vehicle", "data-name": v.name, "aria-label": `vehicle ${v.name}` },
      el("h3", {}, el("button", { type: "button", onclick: () => { selectedVehicle = v.name; vehiclePlan = null; pollVehicles(); }, text: v.name,
        "aria-pressed": String(selectedVehicle === v.name) })), dl);
  }

  // The selected vehicle's telemetry (issue 8's WS /v1/vehicles/{name}/telemetry): during a
  // live flight its positions come in the flight's local frame (position_m), several a second.
  let telemetry = null;

  function closeTelemetry() {
    if (telemetry) telemetry.socket.close();
    telemetry = null;
  }

  function ensureTelemetry(name) {
    if (telemetry && telemetry.name === name) return telemetry;
    closeTelemetry();
    const t = { name, socket: openSocket(`v1/vehicles/${encodeURIComponent(name)}/telemetry`), trail: [], timer: null };
    t.socket.addEventListener("message", (ev) => {
      const msg = JSON.parse(ev.data);
      if (msg.type !== "position" || !msg.position_m) return;
      const last = t.trail[t.trail.length - 1];
      if (!last || Math.hypot(last[0] - msg.position_m[0], last[1] - msg.position_m[1]) > 0.2) t.trail.push(msg.position_m);
      t.trail = t.trail.slice(-3000);
      if (!t.timer && t.draw) t.timer = setTimeout(() => { t.timer = null; if (telemetry === t && t.draw) t.draw(); }, 250);
    });
    telemetry = t;
    return t;
  }

  async function drawVehicleMap(v) {
    const up = v.last_upload;
    const div = $("#vehicle-map");
    if (v.controlled_by) {
      // A live flight: the controlling session's decided path and the telemetry trail.
      const t = ensureTelemetry(v.name);
      const h = await api(`v1/sessions/${v.controlled_by}`);
      div.hidden = false;
      t.draw = () => drawMap(div, {
        points: h.breaking_points_m, start: h.breaking_points_m[0], end: h.breaking_points_m[h.breaking_points_m.length - 1],
        groups: h.groups, users: [], airspace: h.airspace, vehicle: t.trail.length ? { name: v.name, trail: t.trail } : null,
        title: `${v.name}: live flight of session ${v.controlled_by} (${v.flight ? v.flight.state : ""})`,
      });
      await t.draw();
      return;
    }
    closeTelemetry();
    if (!up || !up.plan_id) { div.hidden = true; return; }
    div.hidden = false;
    if (!vehiclePlan || vehiclePlan.id !== up.plan_id) {
      const [plan, req] = await Promise.all([api(`v1/plans/${up.plan_id}`), api(`v1/plans/${up.plan_id}/request`)]);
      vehiclePlan = { id: up.plan_id, plan, request: req };
    }
    const trail = trails.get(v.name) || [];
    await drawMap(div, {
      points: vehiclePlan.plan.breaking_points_m, start: vehiclePlan.request.uav.start_m, end: vehiclePlan.request.uav.end_m,
      groups: vehiclePlan.plan.groups, users: planUsers(vehiclePlan.request), airspace: vehiclePlan.plan.airspace,
      vehicle: trail.length ? { name: v.name, trail } : null, title: `${v.name}: plan ${up.plan_id} (last upload)`,
    });
  }

  async function pollVehicles() {
    clearTimeout(vehicleTimer);
    try {
      const list = await api("v1/vehicles");
      for (const v of list.items) {
        if (v.position_m) {
          const trail = trails.get(v.name) || [];
          const last = trail[trail.length - 1];
          if (!last || Math.hypot(last[0] - v.position_m[0], last[1] - v.position_m[1]) > 0.2) trail.push(v.position_m);
          trails.set(v.name, trail.slice(-2000));
        }
      }
      if (!selectedVehicle && list.items.length) selectedVehicle = list.items[0].name;
      const cards = $("#vehicle-cards");
      cards.replaceChildren(...list.items.map(vehicleCard));
      if (!list.items.length) cards.append(el("p", { text: "No vehicles are configured (SKYCAST_VEHICLES)." }));
      const chosen = list.items.find((v) => v.name === selectedVehicle);
      if (chosen) await drawVehicleMap(chosen);
      showBanner("");
    } catch (err) {
      showBanner(`vehicles: ${err.message}`);
    }
    // The vehicle panel polls GET /v1/vehicles (1 s); the live position stream is issue 8's
    // WS /v1/vehicles/{name}/telemetry, to be used here once it is on main.
    if (route().view === "vehicles") vehicleTimer = setTimeout(pollVehicles, 1000);
  }

  // ---------------------------------------------------------------- a plan's live flight
  // Issue 25: every vehicle of a plan's flight (a fleet: one per UAV), from GET
  // v1/plans/{id}/flight and WS v1/plans/{id}/flight/telemetry (positions tagged with uav).
  let fleetWatch = null;

  function closeFleet() {
    if (!fleetWatch) return;
    fleetWatch.socket.close();
    clearTimeout(fleetWatch.timer);
    clearTimeout(fleetWatch.poll);
    fleetWatch = null;
  }

  function fleetMembers(view) {
    if (view.fleet) return view.flights;
    return { [view.vehicle]: view };
  }

  async function drawFleet(w) {
    const members = fleetMembers(w.view);
    const traces = [];
    Object.keys(members).forEach((uav, k) => {
      const f = members[uav];
      const targets = (f.targets || []).map((t) => t.target_m);
      if (targets.length) {
        traces.push({
          type: "scatter", mode: "lines+markers", name: `${uav} targets`, legendgroup: uav,
          x: targets.map((p) => p[0]), y: targets.map((p) => p[1]),
          line: { color: colour(k), width: 1.5, dash: "dot" }, marker: { color: colour(k), size: 6, symbol: symbol(k) },
          hoverinfo: "skip", meta: { kind: "fleet_targets", uav },
        });
      }
      const trail = w.trails[uav] || [];
      if (trail.length) {
        const now = trail[trail.length - 1];
        traces.push({
          type: "scatter", mode: "lines", name: `${uav} track`, legendgroup: uav,
          x: trail.map((p) => p[0]), y: trail.map((p) => p[1]),
          line: { color: colour(k), width: 2.5 }, hoverinfo: "skip", meta: { kind: "fleet_track", uav },
        });
        traces.push({
          type: "scatter", mode: "markers+text", name: `${uav} (${f.vehicle})`, legendgroup: uav,
          x: [now[0]], y: [now[1]], text: [uav], textposition: "top center", textfont: { size: 13 },
          marker: { symbol: symbol(k), size: 16, color: colour(k), line: { color: "#1b1f24", width: 1.5 } },
          hovertext: [pointText(`${uav} on ${f.vehicle}`, now)], hoverinfo: "text",
          meta: { kind: "fleet_vehicle", uav, vehicle: f.vehicle },
        });
      }
    });
    const layout = {
      margin: { l: 60, r: 16, t: 30, b: 40 },
      title: { text: `flight of plan ${w.id}: ${w.view.state}`, font: { size: 14 } },
      xaxis: { title: { text: "east (m)" }, showgrid: true, gridcolor: "#e4e8ec", zeroline: false },
      yaxis: { title: { text: "north (m)" }, showgrid: true, gridcolor: "#e4e8ec", zeroline: false, scaleanchor: "x", scaleratio: 1 },
      legend: { orientation: "h", x: 0, y: -0.2, yanchor: "top", font: { size: 11 } },
      hovermode: "closest", plot_bgcolor: "#fff",
    };
    await Plotly.react($("#fleet-map"), traces, layout, PLOT_CONFIG);
  }

  function fleetFacts(w) {
    const v = w.view;
    const pairs = [["state", `${v.state}${v.reason ? ` (${v.reason})` : ""}`], ["vehicles", String(Object.keys(fleetMembers(v)).length)]];
    if (v.fleet) pairs.push(["released slot", String(v.released_slot ?? "–")], ["least segment distance", v.min_segment_distance_m === null || v.min_segment_distance_m === undefined ? "–" : `${fmt(v.min_segment_distance_m, 1)} m`]);
    facts($("#fleet-facts"), pairs);
    const body = $("#fleet-table tbody");
    body.replaceChildren(...Object.entries(fleetMembers(v)).map(([uav, f]) => el("tr", { "data-uav": uav },
      el("td", { text: uav }), el("td", { text: f.vehicle }), el("td", { text: f.state }),
      el("td", { text: String(f.slot) }), el("td", { text: f.reason || "" }))));
  }

  async function showFleet(id) {
    closeFleet();
    const w = { id, view: await api(`v1/plans/${id}/flight`), trails: {}, timer: null, poll: null };
    $("#fleet-title").textContent = `Plan ${id}: live flight`;
    for (const uav of Object.keys(fleetMembers(w.view))) w.trails[uav] = [];
    fleetWatch = w;
    const redraw = () => {
      if (fleetWatch !== w || w.timer) return;
      w.timer = setTimeout(() => { w.timer = null; if (fleetWatch === w) { fleetFacts(w); drawFleet(w); } }, 250);
    };
    const refresh = async () => {
      try { w.view = await api(`v1/plans/${id}/flight`); } catch (err) { /* keep the last view */ }
      redraw();
    };
    w.socket = openSocket(`v1/plans/${encodeURIComponent(id)}/flight/telemetry`);
    w.socket.addEventListener("message", (ev) => {
      const msg = JSON.parse(ev.data);
      const uav = msg.uav === null || msg.uav === undefined ? msg.vehicle : msg.uav;
      if (msg.type === "position" && msg.position_m && w.trails[uav]) {
        const t = w.trails[uav];
        const last = t[t.length - 1];
        if (!last || Math.hypot(last[0] - msg.position_m[0], last[1] - msg.position_m[1]) > 0.2) t.push(msg.position_m);
        w.trails[uav] = t.slice(-3000);
        redraw();
      } else if (["flight", "target", "reached"].includes(msg.type)) {
        refresh();
      }
    });
    const poll = async () => {
      if (fleetWatch !== w) return;
      await refresh();
      w.poll = setTimeout(poll, 1000);
    };
    w.poll = setTimeout(poll, 1000);
    fleetFacts(w);
    await drawFleet(w);
  }

  // ---------------------------------------------------------------- routing
  function route() {
    const parts = window.location.hash.replace(/^#\/?/, "").split("/").filter(Boolean);
    if (parts[0] === "plans" && parts[1] && parts[2] === "flight") return { view: "fleet", id: parts[1] };
    if (parts[0] === "plans" && parts[1]) return { view: "plan", id: parts[1] };
    if (parts[0] === "sessions" && parts[1]) return { view: "session", id: parts[1] };
    if (["plans", "new", "sessions", "vehicles"].includes(parts[0])) return { view: parts[0] };
    return { view: "plans" };
  }

  async function navigate() {
    const r = route();
    if (feed) { feed.abort(); feed = null; }
    clearTimeout(vehicleTimer);
    if (r.view !== "vehicles") closeTelemetry();
    if (r.view !== "fleet") closeFleet();
    showBanner("");
    document.querySelectorAll("main > section").forEach((s) => { s.hidden = s.dataset.view !== r.view; });
    const tab = { plan: "plans", session: "sessions", fleet: "plans" }[r.view] || r.view;
    document.querySelectorAll(".top nav a").forEach((a) => {
      if (a.dataset.view === tab) a.setAttribute("aria-current", "page"); else a.removeAttribute("aria-current");
    });
    document.body.dataset.view = r.view;
    try {
      if (r.view === "plans") await showPlans();
      else if (r.view === "plan") await showPlan(r.id);
      else if (r.view === "fleet") await showFleet(r.id);
      else if (r.view === "new") { if (!$("#editor").value) await loadExample(); }
      else if (r.view === "sessions") await showSessions();
      else if (r.view === "session") await showSession(r.id);
      else if (r.view === "vehicles") await pollVehicles();
    } catch (err) {
      showBanner(err instanceof ApiError ? `HTTP ${err.status}: ${err.message}` : String(err));
    }
    document.body.dataset.ready = r.view;
  }

  function init() {
    $("#forget-token").hidden = !token();
    $("#forget-token").addEventListener("click", () => { window.sessionStorage.removeItem(TOKEN_KEY); $("#forget-token").hidden = true; navigate(); });
    $("#plans-prev").addEventListener("click", () => { plansOffset = Math.max(0, plansOffset - PAGE); showPlans(); });
    $("#plans-next").addEventListener("click", () => { plansOffset += PAGE; showPlans(); });
    $("#sessions-prev").addEventListener("click", () => { sessionsOffset = Math.max(0, sessionsOffset - PAGE); showSessions(); });
    $("#sessions-next").addEventListener("click", () => { sessionsOffset += PAGE; showSessions(); });
    $("#plan-form").addEventListener("submit", submitPlan);
    $("#reset-example").addEventListener("click", loadExample);
    $("#editor").addEventListener("scroll", placeMarkers);
    $("#origin-form").addEventListener("submit", async (ev) => {
      ev.preventDefault();
      const o = origin();
      if (!o || !currentPlan) return;
      try {
        const items = await api(`v1/plans/${currentPlan.plan.id}/mission?${new URLSearchParams({ format: "items", lat: o.lat, lon: o.lon, alt: o.alt })}`);
        await drawPlan(latlonOf(currentPlan.plan.breaking_points_m, items));
      } catch (err) {
        showBanner(`origin: ${err.message}`);
      }
    });
    $("#download-plan").addEventListener("click", () => download("qgc-plan", "plan"));
    $("#download-wpl").addEventListener("click", () => download("wpl", "waypoints"));
    window.addEventListener("hashchange", navigate);
    navigate();
  }

  window.skycast = { drawMap, drawCharts, fieldLines }; // for the browser tests and the console
  init();
})();
