// The mavsearch map: live frames over /ws, or a finished run from /api/replay with a
// time slider. Positions arrive in grid cells; the area's corners place them.
"use strict";
const state = { frames: 0, last: null, heat: "psi" };
window.mavsearch = state;

(async function main() {
  const setup = await (await fetch("/api/setup")).json();
  const W = setup.width, H = setup.height, c = setup.corners;
  const g2ll = (x, y) => {  // bilinear between the corners: the grid is a few km wide
    const u = x / W, v = y / H;
    const mix = (i) => (1 - u) * (1 - v) * c.sw[i] + u * (1 - v) * c.se[i]
      + u * v * c.ne[i] + (1 - u) * v * c.nw[i];
    return [mix(0), mix(1)];
  };
  const map = L.map("map", { zoomSnap: 0.25 });
  if (setup.tiles) L.tileLayer(setup.tiles, { maxZoom: 19 }).addTo(map);
  map.fitBounds([c.sw, c.ne], { padding: [20, 20] });
  document.getElementById("title").textContent = `mavsearch: ${setup.scenario}`;
  // The grid over plain coordinates: cell lines, then the area's border.
  const grid = L.layerGroup().addTo(map);
  for (let x = 0; x <= W; x++) L.polyline([g2ll(x, 0), g2ll(x, H)], { color: "#999", weight: 0.5, interactive: false }).addTo(grid);
  for (let y = 0; y <= H; y++) L.polyline([g2ll(0, y), g2ll(W, y)], { color: "#999", weight: 0.5, interactive: false }).addTo(grid);
  L.polygon([c.sw, c.se, c.ne, c.nw], { color: "#333", weight: 2, fill: false }).addTo(map);

  const canvas = document.createElement("canvas");
  canvas.width = W; canvas.height = H;
  let heatLayer = null;
  const dyn = L.layerGroup().addTo(map);

  function drawHeat(values) {
    if (heatLayer) { map.removeLayer(heatLayer); heatLayer = null; }
    if (!values || state.heat === "none") return;
    const ctx = canvas.getContext("2d"), img = ctx.createImageData(W, H);
    let top = 0;
    for (const v of values) top = Math.max(top, v);
    const scale = state.heat === "p" ? (top > 0 ? 1 / top : 0) : 1;
    for (let y = 0; y < H; y++) for (let x = 0; x < W; x++) {
      const v = values[y * W + x] * scale, o = ((H - 1 - y) * W + x) * 4;
      if (state.heat === "p") { img.data[o] = 230; img.data[o + 1] = 60; img.data[o + 2] = 20; img.data[o + 3] = 230 * v; }
      else { const g = 255 * (1 - v); img.data[o] = g; img.data[o + 1] = g; img.data[o + 2] = g; img.data[o + 3] = 150; }
    }
    ctx.putImageData(img, 0, 0);
    heatLayer = L.imageOverlay(canvas.toDataURL(), [c.sw, c.ne], { className: "heat " + state.heat, interactive: false }).addTo(map);
    heatLayer.bringToBack();
  }

  function draw(f) {
    state.frames += 1; state.last = f;
    dyn.clearLayers();
    drawHeat(state.heat === "p" ? f.p : f.psi);
    const at = {};
    for (const v of f.vehicles) at[v.n] = g2ll(v.x, v.y);
    for (const [i, j] of f.links) {
      L.polyline([at[i + 1], at[j + 1]], { color: "#2a7", weight: 2, dashArray: "4 4", className: "link" }).addTo(dyn);
    }
    for (const v of f.vehicles) {
      const colour = setup.uav_colours[v.n - 1], lost = v.status !== "searching";
      if (v.track.length > 1) L.polyline(v.track.map(([x, y]) => g2ll(x + 0.5, y + 0.5)), { color: colour, weight: 2, opacity: 0.8, className: "track" }).addTo(dyn);
      if (v.plan.length > 0) L.polyline([at[v.n], ...v.plan.map(([x, y]) => g2ll(x + 0.5, y + 0.5))], { color: colour, weight: 2, dashArray: "2 6", className: "plan" }).addTo(dyn);
      if (f.range_m !== null && f.range_m < 1e6 && !lost) L.circle(at[v.n], { radius: f.range_m, color: colour, weight: 1, fill: false, opacity: 0.5, className: "range" }).addTo(dyn);
      if (v.hdg !== null) {  // a short heading stick, compass degrees
        const r = Math.PI * v.hdg / 180, len = 0.8;
        L.polyline([at[v.n], g2ll(v.x + len * Math.sin(r), v.y + len * Math.cos(r))], { color: colour, weight: 3, className: "heading" }).addTo(dyn);
      }
      L.circleMarker(at[v.n], { radius: 7, color: lost ? "#777" : "#fff", weight: 2, fillColor: lost ? "#bbb" : colour,
        fillOpacity: 1, className: "vehicle" + (lost ? " lost" : "") })
        .bindTooltip(`UAV ${v.n}: ${v.status} ${v.mode}`).addTo(dyn);
    }
    for (const d of f.detections || []) {  // this step's sensor reports: a square on the cell
      L.rectangle([g2ll(d.x, d.y), g2ll(d.x + 1, d.y + 1)], { color: d.false ? "#888" : "#d00", weight: 2,
        fill: false, dashArray: d.false ? "3 3" : null, className: "detection" })
        .bindTooltip(`${d.false ? "false alarm" : "detection"} by UAV ${d.vehicle}`).addTo(dyn);
    }
    for (const cap of f.captures) {
      L.circleMarker(g2ll(cap.x, cap.y), { radius: 6, color: "#000", weight: 1, fillColor: setup.class_colours[cap.cls], fillOpacity: 1, className: "capture" })
        .bindTooltip(`captured: class ${cap.cls} by UAV ${cap.vehicle} at ${cap.t} s`).addTo(dyn);
    }
    const caps = Object.keys(setup.targets).filter((k) => setup.targets[k] > 0)
      .map((k) => `<span class="swatch" style="background:${setup.class_colours[k]}"></span> ${k}: ${f.captured[k]}/${setup.targets[k]}`).join(" &nbsp;");
    document.getElementById("figures").innerHTML = [
      `<div id="fig-time">mission time ${f.t.toFixed(0)} s (step ${f.k + 1}/${f.steps})</div>`,
      f.speed ? `<div>speed x${f.speed}</div>` : "",
      `<div id="fig-coverage">coverage ${f.coverage === null ? "-" : (100 * f.coverage).toFixed(1) + " %"}</div>`,
      `<div id="fig-captures">captures per class: ${caps}</div>`,
      f.exchanges === null ? "" : `<div id="fig-exchanges">map exchanges ${f.exchanges}</div>`,
      `<div>R(t) ${f.range_m === null ? "unlimited" : (f.range_m / 1000).toFixed(1) + " km"}</div>`,
      `<div id="fig-failures">failures: ${f.failures.length ? f.failures.map((n) => "UAV " + n).join(", ") : "none"}</div>`,
    ].join("");
    document.getElementById("vehicles").innerHTML = f.vehicles.map((v) =>
      `<tr><td><span class="swatch" style="background:${setup.uav_colours[v.n - 1]}"></span> UAV ${v.n}</td><td>${v.status}</td><td>${v.mode}</td></tr>`).join("");
  }

  for (const input of document.querySelectorAll("input[name=heat]")) {
    input.addEventListener("change", () => { state.heat = input.value; if (state.last) draw(state.last); });
  }

  if (setup.mode === "replay") {
    const frames = await (await fetch("/api/replay")).json();
    const slider = document.getElementById("slider"), play = document.getElementById("play");
    document.getElementById("replay").hidden = false;
    slider.max = Math.max(frames.length - 1, 0);
    // The target-probability map comes every few steps: a frame shows the latest one.
    let p = null;
    for (const f of frames) { if (f.p) p = f.p; else f.p = p; }
    const at = (i) => {  // a replay frame with its tracks: the cells each vehicle flew, 0..i
      const f = frames[i];
      for (const v of f.vehicles) {
        if (v.track) continue;
        v.track = frames.slice(0, i + 1).flatMap((g) => g.vehicles
          .filter((u) => u.n === v.n && u.flew).map((u) => u.cell));
      }
      return f;
    };
    slider.addEventListener("input", () => draw(at(+slider.value)));
    let timer = null;
    play.addEventListener("click", () => {
      if (timer) { clearInterval(timer); timer = null; play.textContent = "play"; return; }
      play.textContent = "pause";
      timer = setInterval(() => {
        if (+slider.value >= frames.length - 1) { clearInterval(timer); timer = null; play.textContent = "play"; return; }
        slider.value = +slider.value + 1; draw(at(+slider.value));
      }, 250);
    });
    if (!p) {  // a headless run (simulate), or an older flight log, has none
      const input = document.querySelector("input[name=heat][value=p]");
      input.disabled = true;
      input.parentElement.title = "not recorded in this run (simulate keeps no target-probability map)";
    }
    if (frames.length) draw(at(0));
  } else {
    const connect = () => {
      const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
      ws.onmessage = (msg) => draw(JSON.parse(msg.data));
      ws.onclose = () => setTimeout(connect, 2000);
    };
    connect();
  }
})();
