// cbc view: polls the server's JSON and redraws what changed (plotly.js, served from its wheel).
"use strict";

const POLL_MS = 400;
const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2",
                "#7f7f7f", "#bcbd22"];
const LAYOUT = { margin: { l: 64, r: 16, t: 30, b: 44 }, hovermode: "closest", showlegend: true,
                 legend: { font: { size: 10 } }, font: { size: 11 } };
const CONFIG = { responsive: true, displaylogo: false, displayModeBar: "hover" };
// above the plot, not beside it: the narrow panels' plots keep their width, a right axis its numbers
const TOP_LEGEND = { font: { size: 10 }, orientation: "h", x: 0, y: 1.02, yanchor: "bottom" };

const state = { version: -1, scurves: {}, keys: {}, curvesKey: "", model: null, modelTicked: null };

const $ = (id) => document.getElementById(id);
const fmt = (v, d) => (v === null || v === undefined ? "" : Number(v).toPrecision(d));
const get = (url) => fetch(url, { cache: "no-store" }).then((r) => (r.ok ? r.json() : null));

function row(cells, cls, title) {
  const tr = document.createElement("tr");
  tr.className = cls;
  cells.forEach((c, i) => {
    const td = document.createElement("td");
    td.textContent = c;
    if (i === cells.length - 1) { td.className = "note"; td.title = title || c; }
    tr.appendChild(td);
  });
  return tr;
}

function drawTable(s) {
  const body = $("status").tBodies[0];
  const rows = [];
  for (const r of s.scurves) {
    rows.push(row([r.index, fmt(r.frequency_hz, 5), r.status, r.points, fmt(r.experiment_time_s, 4), r.message || ""],
                  r.status, r.message));
  }
  for (const c of s.curves) {
    const span = c.frequency_hz ? `${fmt(c.frequency_hz[0], 4)}–${fmt(c.frequency_hz[1], 4)}` : "";
    rows.push(row([c.name, span, c.status || "", c.points, fmt(c.experiment_time_s, 4), c.message || ""],
                  c.status || "", c.message));
  }
  body.replaceChildren(...rows);
}

function drawHeader(s) {
  $("file").textContent = s.file;
  document.title = `cbc view: ${s.file}`;
  const st = $("state");
  st.textContent = s.state;
  st.className = s.state.split(" ")[0];
  const done = s.scurves.filter((r) => !["running", "pending"].includes(r.status)).length;
  const points = s.scurves.reduce((a, r) => a + (r.points || 0), 0);
  const curveOnly = !s.scurves.length && s.curves.length;   // a pll, backbone or arclength run's file
  $("scurves-box").classList.toggle("hidden", !!curveOnly);
  $("meta").textContent = curveOnly
    ? `${s.rig} rig · ${s.curves.length} curve(s) · ${s.curves.reduce((a, c) => a + (c.points || 0), 0)} points`
    : `${s.rig} rig · ${done}/${s.scurves.length} S-curves · ${points} points`;
  $("note").textContent = s.note || "";
  const link = $("link");
  if (s.link) {
    link.classList.remove("hidden");
    const dl = link.querySelector("dl");
    const items = [["lost packets", s.link.lost_packets], ["recaptured periods", s.link.recaptured_periods],
                   ["links lost", s.link.links_lost],
                   ["safety", s.link.safety.length ? s.link.safety.join("; ") : "no trip"]];
    dl.replaceChildren(...items.flatMap(([k, v]) => {
      const dt = document.createElement("dt"); dt.textContent = k;
      const dd = document.createElement("dd"); dd.textContent = v; return [dt, dd];
    }));
  }
}

function drawScurves() {
  const traces = [];
  const model = $("model-box").checked && state.model && state.model.scurves ? state.model.scurves : {};
  const indices = Object.keys(state.scurves).map(Number).sort((a, b) => a - b);
  for (const i of indices) {
    const m = model[String(i)];
    if (m) {
      traces.push({ x: m.force_amplitude, y: m.response_amplitude, mode: "lines", showlegend: false, hoverinfo: "skip",
                    line: { color: "#b0b6c0", width: 1, dash: "dot" } });
    }
  }
  indices.forEach((i, k) => {
    const s = state.scurves[i];
    const color = COLORS[k % COLORS.length];
    const stable = s.stable;
    const symbols = stable ? stable.map((v) => (v === 1 ? "circle" : v === 0 ? "circle-open" : "x-thin-open")) : "circle";
    traces.push({ x: s.force_amplitude, y: s.response_amplitude, mode: s.points > 400 ? "lines" : "lines+markers",
                  name: `${fmt(s.frequency_hz, 5)} Hz${s.status === "running" ? " (running)" : ""}`,
                  line: { color, width: 1.2 }, marker: { color, size: 5, symbol: symbols },
                  hovertemplate: "F<sub>f</sub> %{x:.4g} N<br>X<sub>f</sub> %{y:.4g} m<extra>%{fullData.name}</extra>" });
  });
  Plotly.react("scurves", traces, { ...LAYOUT, xaxis: { title: { text: "F_f [N]" } }, yaxis: { title: { text: "X_f [m]" }, exponentformat: "e" } },
               CONFIG);
}

function drawLatest(p) {
  if (!p || !p.x) { return; }
  $("latest-box").classList.remove("hidden");
  const rate = p.sample_rate_hz || 1;
  const t = p.x.map((_, j) => (1e3 * j) / rate);
  const which = p.curve ? p.curve : `S-curve ${p.index}`;
  $("latest-title").textContent = `Latest point: ${which} (${fmt(p.frequency_hz, 5)} Hz), point ${p.point}, its last period`;
  Plotly.react("latest", [
    { x: t, y: p.x, name: "x [m]", mode: "lines", line: { color: "#1f77b4" } },
    { x: t, y: p.f, name: "f [N]", mode: "lines", yaxis: "y2", line: { color: "#d62728" } },
  ], { ...LAYOUT, xaxis: { title: { text: "t [ms]" } }, yaxis: { title: { text: "x [m]" }, exponentformat: "e" },
       yaxis2: { title: { text: "f [N]" }, overlaying: "y", side: "right" }, margin: { ...LAYOUT.margin, r: 60 },
       legend: TOP_LEGEND }, CONFIG);
}

function drawCurves(c) {
  const frc = [], folds = [];
  let k = 0, harmonic = 1, subharmonic = 1;
  for (const [name, v] of Object.entries(c)) {
    const color = COLORS[k++ % COLORS.length];
    if (v.type === "frc" || v.type === "backbone") {
      // a lock on harmonic h > 1 (a superharmonic resonance): the curve is that harmonic's amplitude
      const h = v.harmonic || 1, amp = h > 1 && v.harmonic_amplitude ? v.harmonic_amplitude : v.response_amplitude;
      const nu = v.subharmonic || 1;   // a 1:nu subharmonic branch: its base component, against the forcing frequency
      harmonic = Math.max(harmonic, h);
      subharmonic = Math.max(subharmonic, nu);
      const label = (v.type === "backbone" ? "backbone" : `${name}${v.set_force != null ? ` (${fmt(v.set_force, 3)} N)` : ""}`)
        + (h > 1 ? `, harmonic ${h}` : "") + (nu > 1 ? `, 1:${nu} subharmonic` : "");
      // each piece of the FRC its own trace (an isola closed on itself), never a line between two
      const pieces = v.branch ? [...new Set(v.branch)] : [0];
      for (const b of pieces) {
        const idx = v.frequency_hz.map((_, j) => j).filter((j) => !v.branch || v.branch[j] === b);
        const closed = v.branch_closed && v.branch_closed[b];
        const sym = v.stable ? idx.map((j) => (v.stable[j] ? "circle" : "circle-open")) : "circle";
        frc.push({ x: idx.map((j) => v.frequency_hz[j]), y: idx.map((j) => amp[j]),
                   name: b === 0 ? label : `${label}: ${closed ? "isola" : "piece"} ${b}`, legendgroup: name,
                   showlegend: b === 0 || !!closed, mode: v.points > 150 ? "lines" : "lines+markers",
                   line: { color, width: 1.2, dash: closed ? "dot" : "solid" }, marker: { color, size: 4, symbol: sym } });
      }
    } else if (v.type === "folds" && v.force_amplitude) {
      // each branch by itself, in frequency: the upper folds (+1) filled, the lower (-1) open (a
      // manifold's fold curve comes from a contour, its points in no order along the curve)
      for (const [kind, label, symbol] of [[1, "upper", "circle"], [-1, "lower", "circle-open"]]) {
        const idx = v.frequency_hz.map((_, j) => j).filter((j) => (v.kind ? v.kind[j] === kind : kind === 1))
          .sort((a, b) => v.frequency_hz[a] - v.frequency_hz[b]);
        if (!idx.length) { continue; }
        const pick = (a) => idx.map((j) => a[j]);
        folds.push({ x: pick(v.frequency_hz), y: pick(v.force_amplitude), name: `${name} ${label} (${v.strategy || "measured"})`,
                     mode: idx.length > 150 ? "lines" : "lines+markers", line: { color, width: 1.2 },
                     marker: { color, size: 6, symbol },
                     error_y: v.force_std ? { array: pick(v.force_std).map((s) => 2 * (s || 0)), visible: true, width: 2 } : undefined });
      }
      if (v.cusp_frequency_hz != null && v.cusp_force != null) {
        folds.push({ x: [v.cusp_frequency_hz], y: [v.cusp_force], name: `${name} cusp`, mode: "markers",
                     marker: { symbol: "star", size: 13, color } });
      }
    } else if (v.type === "manifold") {
      $("manifold-box").classList.remove("hidden");
      Plotly.react("manifold", [{ type: "contour", x: v.frequency_hz, y: v.response_amplitude, z: transpose(v.force_grid),
                                  colorbar: { title: { text: "F_f [N]" } }, contours: { coloring: "heatmap" } }],
                   { ...LAYOUT, xaxis: { title: { text: "f [Hz]" } }, yaxis: { title: { text: "X_f [m]" }, exponentformat: "e" } }, CONFIG);
    }
  }
  if (frc.length) {
    $("frc-box").classList.remove("hidden");
    Plotly.react("frc", frc, { ...LAYOUT, legend: TOP_LEGEND, xaxis: { title: { text: "f [Hz]" } },
                               yaxis: { title: { text: harmonic > 1 ? `X_${harmonic} [m]` : subharmonic > 1 ? `X_1/${subharmonic} [m]` : "X_f [m]" }, exponentformat: "e" } }, CONFIG);
  }
  if (folds.length) {
    $("folds-box").classList.remove("hidden");
    Plotly.react("folds", folds, { ...LAYOUT, legend: TOP_LEGEND, xaxis: { title: { text: "f [Hz]" } },
                                   yaxis: { title: { text: "F_f [N]" }, type: "log" } }, CONFIG);
  }
}

async function fetchModel() {
  // the model is computed by the server when first asked for (a few seconds), null until then
  if (!$("model-box").checked || state.model) { return false; }
  const m = await get("/api/model");
  if (m) { state.model = m; return true; }
  return false;
}

function transpose(grid) {
  // manifold force_amplitude is (frequency, amplitude); plotly's z is (y, x)
  if (!grid || !grid.length) { return grid; }
  return grid[0].map((_, j) => grid.map((r) => r[j]));
}

async function tick() {
  try {
    const s = await get("/api/summary");
    if (!s) { return; }
    if (s.version !== state.version || s.state === "busy") {
      state.version = s.version;
      drawHeader(s);
      drawTable(s);
      const changed = s.scurves.filter((r) => r.status !== "pending" &&
                                       state.keys[r.index] !== `${r.status}:${r.points}:${r.experiment_time_s}`);
      const got = await Promise.all(changed.map((r) => get(`/api/scurve/${r.index}`)));
      got.forEach((d, k) => { if (d) { state.scurves[d.index] = d; const r = changed[k];
                                       state.keys[r.index] = `${r.status}:${r.points}:${r.experiment_time_s}`; } });
      if (state.modelTicked === null) { state.modelTicked = true; $("model-box").checked = !!s.model; }
      await fetchModel();
      if (changed.length || state.model) { drawScurves(); }
      drawLatest(await get("/api/latest"));
      const ck = JSON.stringify(s.curves.map((c) => [c.name, c.points, c.status]));
      if (ck !== state.curvesKey) { state.curvesKey = ck; drawCurves(await get("/api/curves")); }
    } else if ($("model-box").checked && !state.model) {
      if (await fetchModel()) { drawScurves(); }
    }
  } catch (e) {
    $("note").textContent = `the view server does not answer (${e.message}); the run may have ended`;
  } finally {
    setTimeout(tick, POLL_MS);
  }
}

$("model-box").addEventListener("change", async () => { await fetchModel(); drawScurves(); });
tick();
