// The scenario page of the run viewer: animated bird's-eye replays (one panel per planner,
// synchronised), plans, agents' futures, lights, MBAPPE tree, failure markers, timelines.
// Data: window.SCENARIO (reports/viewer/data.py): integer decimetres relative to the origin,
// delta-encoded; headings in degrees.
"use strict";
(function () {
  var S = window.SCENARIO;
  var COLOURS = ["#1f77b4", "#ff7f0e", "#9467bd", "#e377c2", "#17becf"];  // only for pages without colours
  var EXPERT = S.expert_colour || "#2ca02c";  // the logged ego; no configuration has it (reports/colours.py)
  var VIRIDIS = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  function viridis(f) {  // f in [0, 1] -> "rgb(...)", as matplotlib's viridis (5 stops)
    f = Math.max(0, Math.min(1, f)) * (VIRIDIS.length - 1);
    var k = Math.min(VIRIDIS.length - 2, Math.floor(f)), u = f - k, a = VIRIDIS[k], b = VIRIDIS[k + 1];
    return "rgb(" + [0, 1, 2].map(function (c) { return Math.round(a[c] + u * (b[c] - a[c])); }).join(",") + ")";
  }
  var KIND_COLOURS = ["#7d8fa6", "#8e44ad", "#c0392b", "#555555"];  // vehicle, bicycle, pedestrian, static
  var LANE_STYLE = [["#c9c9c9", 1], ["#d3d3d3", 1], ["#e6e0d2", 1], ["#eeeeee", 1], ["#dfe8d8", 1]];
  var BOUNDS = {lon_accel: [-4.05, 2.40], lat_accel: [-4.89, 4.89], lon_jerk: [-4.13, 4.13], yaw_rate: [-0.95, 0.95],
                yaw_accel: [-1.93, 1.93]};
  var SIGNALS = [["speed", "speed (m/s)"], ["lon_accel", "longitudinal acceleration (m/s²)"],
                 ["lat_accel", "lateral acceleration v·yaw rate (m/s²)"], ["lon_jerk", "longitudinal jerk (m/s³)"],
                 ["yaw_rate", "yaw rate (rad/s)"], ["yaw_accel", "yaw acceleration (rad/s²)"]];
  var FAIL_LABEL = {NC: "at-fault collision", DAC: "off the drivable area", DDC: "wrong way", TTC: "TTC < 0.95 s",
                    SLC: "over the speed limit", C: "comfort bound left"};
  var SIGNAL_SHORT = {lon_accel: "lon acc", lat_accel: "lat acc", lon_jerk: "lon jerk", jerk: "jerk",
                      yaw_rate: "yaw rate", yaw_accel: "yaw acc"};
  function $(id) { return document.getElementById(id); }
  function esc(s) { return String(s).replace(/[&<>"']/g, function (c) { return {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}[c]; }); }

  // --- decoding -------------------------------------------------------------------------------
  function undelta(a) {  // delta-encoded ints (null = absent) -> metres (NaN = absent)
    var out = new Float64Array(a.length), last = 0;
    for (var i = 0; i < a.length; i++) {
      if (a[i] === null) { out[i] = NaN; continue; }
      last += a[i]; out[i] = last / 10;
    }
    return out;
  }
  function line(pair) { return [undelta(pair[0]), undelta(pair[1])]; }
  var frames = S.frames;
  var lanes = S.geo.lanes.map(function (l) { var p = line([l[2], l[3]]); return {kind: l[0], width: l[1], x: p[0], y: p[1]}; });
  var junctions = S.geo.junctions.map(line);
  var expert = S.expert ? line(S.expert) : null;
  var shared = {};
  function agentsOf(key) {
    if (shared[key]) return shared[key];
    var list = (S.shared[key] || []).map(function (a) {
      var o = {id: a.id, kind: a.k, l: a.l, w: a.w, t0: a.t0};
      if (a.n !== undefined) { o.n = a.n; o.sx = a.x / 10; o.sy = a.y / 10; o.sh = a.h; }
      else {
        o.n = a.x.length; o.x = undelta(a.x); o.y = undelta(a.y);
        var h = undelta(a.h); o.h = h.map(function (v) { return v * 10; });
      }
      return o;
    });
    shared[key] = list;
    return list;
  }
  function lightsOf(key) { return S.shared[key] || []; }
  var runs = S.runs.map(function (r, i) {
    var o = {i: i, label: r.label, status: r.status, error: r.error, score: r.score, metrics: r.metrics,
             failures: r.failures, details: r.details, colour: r.colour || COLOURS[i % COLOURS.length],
             signals: r.signals || {}, why: r.why || null, partial: !!r.partial, ticks: r.ticks};
    if (r.ego) {
      o.x = undelta(r.ego.x); o.y = undelta(r.ego.y); o.h = r.ego.h; o.v = r.ego.v; o.size = r.size;
      o.agents = agentsOf(r.agents); o.lights = lightsOf(r.lights);
      o.plans = r.plans; o.pred = r.pred; o.tree = r.tree;
    }
    o.marks = marksOf(o);
    o.parties = {};  // agent id -> [{m: "NC" or "TTC", frame}]: the other party of a failure
    if (o.why) {
      o.why.collisions.forEach(function (c) { if (c.at_fault) (o.parties[c.id] = o.parties[c.id] || []).push({m: "NC", frame: c.frame, cls: c["class"]}); });
      if (o.why.ttc && o.why.ttc.id) (o.parties[o.why.ttc.id] = o.parties[o.why.ttc.id] || []).push({m: "TTC", frame: o.why.ttc.frame});
    }
    return o;
  });
  // failure markers: each metric's first failing frame, and for comfort every stretch out of bounds
  // (reports.metrics.comfort.failure_episodes): a failure at t = 0 is often the filter's edge effect
  function marksOf(run) {
    var out = [];
    Object.keys(run.failures).forEach(function (m) {
      var ft = run.failures[m];
      if (ft === null || (m === "C" && run.why)) return;
      out.push({m: m, frame: Math.round(ft / S.dt), label: m, title: FAIL_LABEL[m]});
    });
    if (run.why) run.why.comfort.forEach(function (e) {
      var name = SIGNAL_SHORT[e.signal] || e.signal;
      out.push({m: "C", frame: e.frame, edge: e.edge, label: "C " + name + (e.edge ? " (filter edge)" : ""),
                title: e.signal + " " + e.peak + " outside its bound from " + (e.frame * S.dt).toFixed(1) + " to " + (e.last * S.dt).toFixed(1) + " s" +
                       (e.edge ? " (within the smoothing window of the first or last frame: an edge effect of the filter)" : "")});
    });
    return out.sort(function (a, b) { return a.frame - b.frame; });
  }
  var decodedPlans = {};
  function planOf(run, t) {
    if (!run.plans || !run.plans[t]) return null;
    var k = run.i + ":" + t;
    if (!decodedPlans[k]) decodedPlans[k] = line(run.plans[t]);
    return decodedPlans[k];
  }

  // --- page -----------------------------------------------------------------------------------
  $("title").textContent = S.id + " — " + S.type + " (map " + S["map"] + ")";
  var summary = [frames + " frames at " + Math.round(1 / S.dt) + " Hz"];
  runs.forEach(function (r) {
    summary.push("<span style='color:" + r.colour + "'>■</span> " + esc(r.label) + ": " +
      (r.status === "unreadable" ? "<b>unreadable</b> (" + esc(r.error) + ")" :
       r.status !== "ok" ? "<b>failed</b> (" + esc(r.error) + ")" : "score " + (r.score === null ? "?" : (100 * r.score).toFixed(1))));
  });
  $("summary").innerHTML = summary.join(" &nbsp; | &nbsp; ");
  var layers = {};
  Array.prototype.forEach.call(document.querySelectorAll("#layers input[data-layer]"), function (el) {
    layers[el.getAttribute("data-layer")] = el.checked;
    el.addEventListener("change", function () { layers[el.getAttribute("data-layer")] = el.checked; drawAll(); });
  });
  // --- the address: #t=K (tick) or #t=Ss (seconds, also any decimal: t=7.5), &z=ZOOM px per m,
  // &p=0,2 (the runs shown), &play=1 (play on load; play=K or play=Ss: play until there, then pause),
  // &rate=2. Seeking rewrites it (replaceState: no history entry), editing it seeks.
  function params() {
    var out = {};
    location.hash.replace(/^#/, "").split("&").forEach(function (kv) {
      if (!kv) return;
      var i = kv.indexOf("=");
      out[i < 0 ? kv : kv.slice(0, i)] = i < 0 ? "" : decodeURIComponent(kv.slice(i + 1));
    });
    return out;
  }
  function tickOf(text) {  // "75" -> tick 75; "7.5s", "7.5", "7s" -> seconds
    if (text === undefined || text === null || text === "") return null;
    var m = /^\s*(\d+(?:\.\d*)?)\s*(s?)\s*$/.exec(String(text));
    if (!m) return null;
    var seconds = m[2] === "s" || m[1].indexOf(".") >= 0;
    return seconds ? Math.round(parseFloat(m[1]) / S.dt) : parseInt(m[1], 10);
  }
  var P = params();
  var shown = runs.map(function (r) { return r.i; });  // every run, side by side
  if (P.p !== undefined) {
    var wanted = P.p.split(",").map(Number).filter(function (i) { return runs[i] !== undefined; });
    if (wanted.length) shown = wanted;
  }
  var panels = [];
  function panelSize(div) {
    var width = Math.max(260, Math.floor(div.clientWidth - 10));
    return [width, Math.round(Math.max(300, Math.min(560, width * 0.72)))];
  }
  function buildPanels() {
    $("panels").innerHTML = "";
    $("panels").style.setProperty("--cols", String(Math.max(1, shown.length)));
    panels = shown.map(function (ri, k) {
      var run = runs[ri];
      var div = document.createElement("div"); div.className = "panel";
      div.innerHTML = "<h3 title='" + esc(run.label) + "'><span class='sw' style='background:" + run.colour + "'></span>" + esc(run.label) + "</h3>";
      var canvas = document.createElement("canvas");
      div.appendChild(canvas);
      var fails = document.createElement("div"); fails.className = "fails";
      var text = "";
      if (run.status === "unreadable") {
        text = "<b>" + esc(run.error) + "</b> ";
      } else if (run.status !== "ok") {
        text = "<b>run failed</b>" + (run.ticks !== null && run.ticks !== undefined ? " at tick " + run.ticks : "") + ": " + esc(run.error) +
          (run.x ? " <span class='note'>(showing the " + run.x.length + " recorded ticks before the failure; a failed run has no metrics and counts 0 in each)</span>"
                 : " <span class='note'>(no history stored: the run failed before it saved one)</span>") + " ";
      }
      run.marks.forEach(function (mk) {
        text += "<button data-t='" + mk.frame + "' title='" + esc(mk.title) + "'" + (mk.edge ? " class='edge'" : "") + ">" +
          esc(mk.label) + " at " + (mk.frame * S.dt).toFixed(1) + " s</button>";
      });
      Object.keys(run.parties).forEach(function (id) {
        run.parties[id].forEach(function (p) {
          text += " <span class='note party'>" + p.m + " other party: <b>" + esc(id) + "</b>" + (p.cls ? " (" + esc(p.cls) + ")" : "") + "</span>";
        });
      });
      var d = run.details || {};
      if (run.status === "ok" && run.metrics && run.metrics.EMP === 0) {
        text += " <b>EMP 0</b>: no progress along the expert route (" + (d.ego_progress_m === null || d.ego_progress_m === undefined ? "?" : d.ego_progress_m.toFixed(1)) +
          " m of the expert's " + (d.expert_progress_m === null || d.expert_progress_m === undefined ? "?" : d.expert_progress_m.toFixed(1)) + " m)";
      }
      if (!text) text = "no metric failed";
      if (run.status === "ok" && d.collision_class) text += " <span class='note'>collision: " + esc(d.collision_class) + "</span>";
      fails.innerHTML = "failures: " + text;
      div.appendChild(fails);
      $("panels").appendChild(div);
      canvas.addEventListener("wheel", function (e) { e.preventDefault(); var z = $("zoom"); z.value = Math.max(1, Math.min(40, +z.value * (e.deltaY < 0 ? 1.15 : 0.87))); drawAll(); });
      return {run: run, canvas: canvas, ctx: canvas.getContext("2d"), k: k, div: div};
    });
    sizePanels();
    Array.prototype.forEach.call(document.querySelectorAll(".fails button"), function (b) {
      b.addEventListener("click", function () { seek(+b.getAttribute("data-t")); });
    });
  }
  function sizePanels() {
    panels.forEach(function (p) { var wh = panelSize(p.div); p.canvas.width = wh[0]; p.canvas.height = wh[1]; });
  }
  var resizing = null;
  window.addEventListener("resize", function () {
    clearTimeout(resizing);
    resizing = setTimeout(function () { sizePanels(); drawAll(); }, 100);
  });
  // which runs are shown: one checkbox per run (all by default; panels share the width)
  if (runs.length > 1) {
    $("pickers").innerHTML = "shown: " + runs.map(function (r) {
      return "<label><input type='checkbox' data-run='" + r.i + "'" + (shown.indexOf(r.i) >= 0 ? " checked" : "") + "> " +
        "<span class='sw' style='background:" + r.colour + "'></span>" + esc(r.label) + "</label>";
    }).join(" ");
    Array.prototype.forEach.call(document.querySelectorAll("#pickers input"), function (box) {
      box.addEventListener("change", function () {
        shown = runs.filter(function (r) { return document.querySelector("#pickers input[data-run='" + r.i + "']").checked; })
          .map(function (r) { return r.i; });
        buildPanels(); drawAll(); writeHash();
      });
    });
  }
  $("legend").innerHTML = [[EXPERT, "expert (logged ego) path and pose"], ["#7d8fa6", "vehicle"], ["#8e44ad", "bicycle"],
    ["#c0392b", "pedestrian"], ["#555555", "static object"], ["#000", "agents' futures: the planner's forecast at 1-3 s, or 3 s at constant velocity (dashed) when the planner records none"],
    ["#d62728", "× failing frame of a metric (comfort: each stretch out of bounds; faint: at the filter's edge); red outline: the other party of a collision or TTC failure"],
    ["linear-gradient(90deg," + viridis(0) + "," + viridis(0.5) + "," + viridis(1) + ")", "MBAPPE tree: branches coloured by value Q (low to high, per tick), width by visits"]].map(function (p) {
    return "<span><span class='sw' style='background:" + p[0] + "'></span>" + p[1] + "</span>";
  }).join("");
  // --- drawing --------------------------------------------------------------------------------
  var tick = 0;
  function view(panel) {
    var run = panel.run, scale = +$("zoom").value, cx, cy;
    if ($("follow").checked && run.x && !isNaN(run.x[Math.min(tick, run.x.length - 1)])) {
      var i = Math.min(tick, run.x.length - 1), ahead = 0.25 * Math.min(panel.canvas.width, panel.canvas.height) / scale;
      cx = run.x[i] + ahead * Math.cos(run.h[i] * Math.PI / 180); cy = run.y[i] + ahead * Math.sin(run.h[i] * Math.PI / 180);  // look ahead
    } else {
      var b = S.box || [0, 0, 100, 100];
      cx = (b[0] + b[2]) / 2; cy = (b[1] + b[3]) / 2;
      scale = Math.min(panel.canvas.width / (b[2] - b[0]), panel.canvas.height / (b[3] - b[1]));
    }
    return {s: scale, cx: cx, cy: cy, w: panel.canvas.width, h: panel.canvas.height};
  }
  function X(v, x) { return v.w / 2 + (x - v.cx) * v.s; }
  function Y(v, y) { return v.h / 2 - (y - v.cy) * v.s; }
  function poly(ctx, v, xs, ys, close) {
    ctx.beginPath();
    var pen = false;
    for (var i = 0; i < xs.length; i++) {
      if (isNaN(xs[i])) { pen = false; continue; }
      if (!pen) { ctx.moveTo(X(v, xs[i]), Y(v, ys[i])); pen = true; } else ctx.lineTo(X(v, xs[i]), Y(v, ys[i]));
    }
    if (close) ctx.closePath();
  }
  function box(ctx, v, x, y, hdeg, l, w, fill, stroke) {
    var h = hdeg * Math.PI / 180, c = Math.cos(h), s = Math.sin(h);
    var pts = [[l / 2, w / 2], [l / 2, -w / 2], [-l / 2, -w / 2], [-l / 2, w / 2]];
    ctx.beginPath();
    pts.forEach(function (p, i) {
      var px = X(v, x + p[0] * c - p[1] * s), py = Y(v, y + p[0] * s + p[1] * c);
      if (i === 0) ctx.moveTo(px, py); else ctx.lineTo(px, py);
    });
    ctx.closePath();
    if (fill) { ctx.fillStyle = fill; ctx.fill(); }
    if (stroke) { ctx.strokeStyle = stroke; ctx.stroke(); }
    // heading tick: the front edge
    ctx.beginPath();
    ctx.moveTo(X(v, x + l / 2 * c - w / 2 * s), Y(v, y + l / 2 * s + w / 2 * c));
    ctx.lineTo(X(v, x + l / 2 * c + w / 2 * s), Y(v, y + l / 2 * s - w / 2 * c));
    ctx.strokeStyle = "#111"; ctx.lineWidth = 1.5; ctx.stroke(); ctx.lineWidth = 1;
  }
  function lightColour(state) {
    if (state === "G" || state === "g") return "#1db31d";
    if (state === "y" || state === "Y") return "#f5c400";
    if (state === "r" || state === "u" || state === "R") return "#e01b1b";
    return "#999";
  }
  var partiesDrawn = 0;
  function drawTree(ctx, v, tree) {
    // tree: [parents, x, y, visits, q (hundredths) or null, mx, my or null] (reports/viewer/data.py)
    var parents = tree[0], tx = tree[1], ty = tree[2], visits = tree[3], q = tree[4], mx = tree[5], my = tree[6];
    var top = Math.max.apply(null, visits.slice(1).concat([1])), lo = Infinity, hi = -Infinity, order = [];
    for (var n = 1; n < parents.length; n++) {
      if (parents[n] < 0) continue;
      order.push(n);
      if (q) { lo = Math.min(lo, q[n]); hi = Math.max(hi, q[n]); }
    }
    order.sort(function (a, b) { return visits[a] - visits[b]; });  // the most visited on top
    ctx.save(); ctx.lineCap = "round";
    order.forEach(function (n) {
      var pi = parents[n], f = Math.sqrt(visits[n] / top);
      ctx.beginPath(); ctx.moveTo(X(v, tx[pi] / 10), Y(v, ty[pi] / 10));
      if (mx && mx[n] !== undefined) ctx.quadraticCurveTo(2 * X(v, mx[n] / 10) - (X(v, tx[pi] / 10) + X(v, tx[n] / 10)) / 2,
                                                          2 * Y(v, my[n] / 10) - (Y(v, ty[pi] / 10) + Y(v, ty[n] / 10)) / 2, X(v, tx[n] / 10), Y(v, ty[n] / 10));
      else ctx.lineTo(X(v, tx[n] / 10), Y(v, ty[n] / 10));
      ctx.strokeStyle = q ? viridis(hi > lo ? (q[n] - lo) / (hi - lo) : 1) : "rgb(118,70,170)";
      ctx.globalAlpha = 0.55 + 0.45 * f; ctx.lineWidth = 1.2 + 3.3 * f; ctx.stroke();
    });
    order.forEach(function (n) {  // each node's end: a dot, its size by visits, its colour by Q
      var f = Math.sqrt(visits[n] / top);
      ctx.globalAlpha = 1; ctx.beginPath(); ctx.arc(X(v, tx[n] / 10), Y(v, ty[n] / 10), 1.5 + 3 * f, 0, 6.3);
      ctx.fillStyle = q ? viridis(hi > lo ? (q[n] - lo) / (hi - lo) : 1) : "rgb(118,70,170)"; ctx.fill();
      ctx.lineWidth = 0.5; ctx.strokeStyle = "#222"; ctx.stroke();
    });
    ctx.restore();
    if (q && order.length) {  // the colour scale of this tick
      var w = 90, x0 = v.w - w - 10, y0 = v.h - 24;
      for (var k = 0; k < w; k++) { ctx.fillStyle = viridis(k / (w - 1)); ctx.fillRect(x0 + k, y0, 1, 8); }
      ctx.fillStyle = "#222"; ctx.font = "11px sans-serif";
      ctx.fillText("tree Q " + (lo / 100).toFixed(2), x0 - 72, y0 + 8); ctx.fillText((hi / 100).toFixed(2), x0 + w + 2 - 30, y0 - 3);
    }
  }
  function draw(panel, t) {
    var ctx = panel.ctx, run = panel.run, v = view(panel);
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#f4f4f0"; ctx.fillRect(0, 0, v.w, v.h);
    ctx.lineCap = "round"; ctx.lineJoin = "round";
    junctions.forEach(function (j) { poly(ctx, v, j[0], j[1], true); ctx.fillStyle = "#d3d3d3"; ctx.fill(); });
    lanes.forEach(function (l) {
      poly(ctx, v, l.x, l.y, false);
      ctx.strokeStyle = LANE_STYLE[l.kind][0]; ctx.lineWidth = Math.max(1, l.width * v.s); ctx.stroke();
    });
    ctx.lineWidth = 1; ctx.setLineDash([4, 6]); ctx.strokeStyle = "#ffffff";
    lanes.forEach(function (l) { if (l.kind === 0) { poly(ctx, v, l.x, l.y, false); ctx.stroke(); } });
    ctx.setLineDash([]);
    if (layers.expert && expert) {
      ctx.globalAlpha = 0.8; poly(ctx, v, expert[0], expert[1], false); ctx.strokeStyle = EXPERT; ctx.lineWidth = 2; ctx.stroke(); ctx.lineWidth = 1; ctx.globalAlpha = 1;
    }
    if (!run.x) {
      ctx.fillStyle = "#a00"; ctx.font = "13px sans-serif";
      ctx.fillText(run.status !== "ok" ? "run failed before any tick was stored: " + String(run.error).slice(0, 80) : "no history stored for this run", 10, 20);
      return;
    }
    var i = Math.min(t, run.x.length - 1);
    // lights
    if (layers.lights) run.lights.forEach(function (L) {
      var state = "o";
      for (var k = 0; k < L.s.length && L.s[k][0] <= t; k++) state = L.s[k][1];
      ctx.beginPath(); ctx.arc(X(v, L.x / 10), Y(v, L.y / 10), Math.max(2.5, 0.7 * v.s), 0, 2 * Math.PI);
      ctx.fillStyle = lightColour(state); ctx.fill(); ctx.strokeStyle = "#333"; ctx.stroke();
    });
    // agents and their futures
    var pred = run.pred && run.pred[t];
    run.agents.forEach(function (a) {
      var j = t - a.t0;
      if (j < 0 || j >= a.n) return;
      var x, y, h;
      if (a.sx !== undefined) { x = a.sx; y = a.sy; h = a.sh; } else { x = a.x[j]; y = a.y[j]; h = a.h[j]; if (isNaN(x)) return; }
      var colour = KIND_COLOURS[a.kind] || "#7d8fa6";
      if (layers.pred && a.kind !== 3) {
        if (pred && pred[a.id]) {
          var p = line(pred[a.id]);
          ctx.beginPath(); ctx.moveTo(X(v, x), Y(v, y));
          for (var q = 0; q < p[0].length; q++) ctx.lineTo(X(v, p[0][q]), Y(v, p[1][q]));
          ctx.strokeStyle = colour; ctx.lineWidth = 2; ctx.stroke(); ctx.lineWidth = 1;
        } else if (!run.pred && a.sx === undefined) {
          var jn = Math.min(j + 1, a.n - 1), speed = 0;
          if (jn > j && !isNaN(a.x[jn])) speed = Math.hypot(a.x[jn] - x, a.y[jn] - y) / S.dt;
          if (speed > 0.2) {
            var hr = h * Math.PI / 180;
            ctx.setLineDash([3, 3]); ctx.beginPath(); ctx.moveTo(X(v, x), Y(v, y));
            ctx.lineTo(X(v, x + 3 * speed * Math.cos(hr)), Y(v, y + 3 * speed * Math.sin(hr)));
            ctx.strokeStyle = colour; ctx.stroke(); ctx.setLineDash([]);
          }
        }
      }
      box(ctx, v, x, y, h, a.l, a.w, colour, "#333");
      var party = run.parties[a.id];
      if (party && layers.marks) {
        var near = party.some(function (p) { return t >= p.frame - 20 && t <= p.frame + 10; });
        ctx.save(); ctx.strokeStyle = "#d62728"; ctx.lineWidth = near ? 4 : 2; ctx.setLineDash(near ? [] : [4, 3]);
        var hr2 = h * Math.PI / 180, c2 = Math.cos(hr2), s2 = Math.sin(hr2), pad = 0.6;
        ctx.beginPath();
        [[1, 1], [1, -1], [-1, -1], [-1, 1]].forEach(function (q, n) {
          var px = X(v, x + q[0] * (a.l / 2 + pad) * c2 - q[1] * (a.w / 2 + pad) * s2), py = Y(v, y + q[0] * (a.l / 2 + pad) * s2 + q[1] * (a.w / 2 + pad) * c2);
          if (n === 0) ctx.moveTo(px, py); else ctx.lineTo(px, py);
        });
        ctx.closePath(); ctx.stroke(); ctx.restore();
        ctx.fillStyle = "#d62728"; ctx.font = (near ? "bold " : "") + "12px sans-serif";
        ctx.fillText(party.map(function (p) { return p.m; }).join("+") + " other party", X(v, x) + 8, Y(v, y) + 16);
        partiesDrawn++;
      }
    });
    // MBAPPE tree

    // expert pose, plan, ego
    var L = run.size[0], W = run.size[1];
    if (layers.expert && expert && t < expert[0].length && !isNaN(expert[0][t])) {
      var eh = t + 1 < expert[0].length ? Math.atan2(expert[1][t + 1] - expert[1][t], expert[0][t + 1] - expert[0][t]) * 180 / Math.PI : run.h[i];
      if (t + 1 < expert[0].length && Math.hypot(expert[1][t + 1] - expert[1][t], expert[0][t + 1] - expert[0][t]) < 0.02) eh = run.h[i];
      ctx.setLineDash([4, 3]); ctx.lineWidth = 2; box(ctx, v, expert[0][t], expert[1][t], eh, L, W, null, EXPERT); ctx.setLineDash([]); ctx.lineWidth = 1;
    }
    if (layers.trail && i > 0) {  // the ego's driven path so far
      ctx.globalAlpha = 0.55; poly(ctx, v, run.x.subarray(0, i + 1), run.y.subarray(0, i + 1), false);
      ctx.strokeStyle = run.colour; ctx.lineWidth = 2; ctx.setLineDash([1, 4]); ctx.stroke(); ctx.setLineDash([]); ctx.lineWidth = 1; ctx.globalAlpha = 1;
    }
    var plan = layers.plan && planOf(run, Math.min(t, frames - 1));
    if (plan) {
      poly(ctx, v, plan[0], plan[1], false); ctx.strokeStyle = run.colour; ctx.lineWidth = 3; ctx.stroke(); ctx.lineWidth = 1;
      for (var pp = 0; pp < plan[0].length; pp += 2) { ctx.beginPath(); ctx.arc(X(v, plan[0][pp]), Y(v, plan[1][pp]), 2.5, 0, 6.3); ctx.fillStyle = run.colour; ctx.fill(); }
    }
    box(ctx, v, run.x[i], run.y[i], run.h[i], L, W, run.colour, "#000");
    var tree = layers.tree && run.tree && run.tree[t];
    if (tree) drawTree(ctx, v, tree);  // over the ego box: the first branches start at its centre
    // failure markers: the ego's position at each metric's first failing frame
    var labelled = {};  // one label per metric within 1.5 s (comfort stretches come in bunches)
    if (layers.marks) run.marks.forEach(function (mk) {
      var k = Math.min(mk.frame, run.x.length - 1), mx = X(v, run.x[k]), my = Y(v, run.y[k]);
      var now = Math.abs(k - t) <= 2, last = labelled[mk.m];
      var label = last !== undefined && k - last < 15 && !now ? "" : mk.label;
      if (label) labelled[mk.m] = k;
      ctx.globalAlpha = mk.edge ? 0.45 : 1;
      ctx.strokeStyle = "#d62728"; ctx.lineWidth = now ? 3 : 2;
      ctx.beginPath(); ctx.moveTo(mx - 6, my - 6); ctx.lineTo(mx + 6, my + 6); ctx.moveTo(mx + 6, my - 6); ctx.lineTo(mx - 6, my + 6); ctx.stroke();
      ctx.lineWidth = 1; ctx.fillStyle = "#d62728"; ctx.font = (now ? "bold " : "") + "12px sans-serif"; if (label) ctx.fillText(label, mx + 8, my - 8);
      ctx.globalAlpha = 1;
    });
    // header text
    ctx.fillStyle = "#000"; ctx.font = "12px sans-serif";
    var text = "t = " + (t * S.dt).toFixed(1) + " s   v = " + (run.v[i] !== undefined ? run.v[i].toFixed(1) : "?") + " m/s";
    if (t >= run.x.length) text += "   (the run " + (run.status !== "ok" ? "failed" : "stopped") + " at tick " + (run.x.length - 1) + ")";
    ctx.fillText(text, 8, 16);
    var active = {};
    run.marks.forEach(function (mk) { if (mk.frame <= t) active[mk.m] = true; });
    active = Object.keys(active);
    if (active.length) { ctx.fillStyle = "#d62728"; ctx.fillText("failed so far: " + active.map(function (m) { return m + " (" + FAIL_LABEL[m] + ")"; }).join(", "), 8, 32); }
  }

  // --- timelines ------------------------------------------------------------------------------
  // one shared canvas per quantity, every run in its colour; "series": failure_details(series=True)
  // (what the metrics threshold, per frame), "signals": speed and the comfort signals as smoothed by
  // the comfort metric. bounds: nuPlan's thresholds, dashed red.
  var TIMELINES = [
    {key: "lead_gap_m", src: "series", lo: 0, label: "distance to the lead vehicle, bumper to bumper (m; nearest object in a straight corridor ahead; gap: none within 80 m)"},
    {key: "ttc_s", src: "series", lo: 0, hi: 3, bounds: [0.95], boundLabel: "TTC bound 0.95 s",
     label: "time to collision (s; gap: nothing hit within the 3 s horizon)"},
    {key: "progress_m", src: "series", lo: 0, expert: "expert_progress", label: "progress along the expert route (m; dashed green: the expert)"},
    {key: "lane_offset_m", src: "series", label: "lateral offset from the lane centre (m, left +; gap: off every lane)"},
    {key: "da_outside_m", src: "series", lo: 0, hi: 0.5, bounds: [0.3], boundLabel: "DAC tolerance 0.3 m",
     label: "distance outside the drivable area, worst corner (m)"}
  ].concat(SIGNALS.map(function (sig) {
    return {key: sig[0], src: "signals", label: sig[1], bounds: BOUNDS[sig[0]], expert: sig[0] === "speed" ? "expert_speed" : null,
            boundLabel: BOUNDS[sig[0]] ? "comfort bound" : null};
  }));
  var TL = {left: 60, right: 10, top: 16, bottom: 14, width: 1240, height: 96};
  function seriesOf(run, tl) {
    if (tl.src === "series") return run.why && run.why.series ? run.why.series[tl.key] : null;
    return run.signals[tl.key];
  }
  var timelines = [];
  TIMELINES.forEach(function (spec) {
    var any = runs.some(function (r) { var s = seriesOf(r, spec); return s && s.length; });
    if (!any) return;
    var c = document.createElement("canvas"); c.width = TL.width; c.height = TL.height;
    c.setAttribute("data-timeline", spec.key); c.title = spec.label + " (click: go to that moment)";
    $("timelines").appendChild(c);
    c.addEventListener("click", function (e) {
      var r = c.getBoundingClientRect(), x = (e.clientX - r.left) * c.width / r.width;
      seek(Math.round((x - TL.left) / (c.width - TL.left - TL.right) * (frames - 1)));
    });
    timelines.push({spec: spec, key: spec.key, canvas: c, ctx: c.getContext("2d"), drawn: null});
  });
  function drawTimeline(tl, t) {
    var spec = tl.spec, ctx = tl.ctx, w = tl.canvas.width, h = tl.canvas.height;
    var left = TL.left, right = TL.right, top = TL.top, bottom = TL.bottom;
    ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, w, h);
    var lo = Infinity, hi = -Infinity, series = [];
    function extend(s) { s.forEach(function (v) { if (v !== null) { lo = Math.min(lo, v); hi = Math.max(hi, v); } }); }
    runs.forEach(function (r) { var s = seriesOf(r, spec); if (s && s.length) { series.push([r, s]); extend(s); } });
    var ref = spec.expert && S[spec.expert];
    if (ref) extend(ref);
    var bound = spec.bounds;
    if (bound) { lo = Math.min(lo, Math.min.apply(null, bound) * 1.1); hi = Math.max(hi, Math.max.apply(null, bound) * 1.1); }
    if (spec.lo !== undefined) lo = Math.min(spec.lo, lo === Infinity ? spec.lo : lo);
    if (spec.hi !== undefined) hi = Math.max(spec.hi, hi === -Infinity ? spec.hi : hi);
    if (!(hi > lo)) { if (lo === Infinity) { lo = 0; } hi = lo + 1; }
    function tx(k) { return left + k / Math.max(1, frames - 1) * (w - left - right); }
    function ty(val) { return top + (hi - val) / (hi - lo) * (h - top - bottom); }
    function path(s) {  // null: a gap in the line
      ctx.beginPath(); var pen = false;
      s.forEach(function (val, k) {
        if (val === null) { pen = false; return; }
        if (!pen) { ctx.moveTo(tx(k), ty(val)); pen = true; } else ctx.lineTo(tx(k), ty(val));
      });
      ctx.stroke();
      s.forEach(function (val, k) {  // lone points (between two gaps) as dots
        if (val !== null && (k === 0 || s[k - 1] === null) && (k === s.length - 1 || s[k + 1] === null)) {
          ctx.fillStyle = ctx.strokeStyle; ctx.fillRect(tx(k) - 1, ty(val) - 1, 2, 2);
        }
      });
    }
    if (lo < 0 && hi > 0) { ctx.strokeStyle = "#eee"; ctx.beginPath(); ctx.moveTo(left, ty(0)); ctx.lineTo(w - right, ty(0)); ctx.stroke(); }
    ctx.fillStyle = "#333"; ctx.font = "11px sans-serif"; ctx.fillText(spec.label, left, 11);
    ctx.fillText(hi.toFixed(hi - lo < 2 ? 2 : 1), 4, top + 8); ctx.fillText(lo.toFixed(hi - lo < 2 ? 2 : 1), 4, h - bottom);
    var drawn = {key: spec.key, lo: lo, hi: hi, bounds: [], left: left, right: right, width: w};
    if (bound) {
      ctx.setLineDash([5, 4]); ctx.strokeStyle = "#d62728"; ctx.lineWidth = 1;
      bound.forEach(function (b) {
        var y = Math.round(ty(b)) + 0.5;
        ctx.beginPath(); ctx.moveTo(left, y); ctx.lineTo(w - right, y); ctx.stroke();
        drawn.bounds.push({value: b, y: y - 0.5});
      });
      ctx.setLineDash([]);
      if (spec.boundLabel) { ctx.fillStyle = "#d62728"; ctx.fillText(spec.boundLabel, w - right - 130, ty(bound[bound.length - 1]) - 3); }
    }
    if (ref) { ctx.strokeStyle = "rgba(44,160,44,0.9)"; ctx.lineWidth = 1.5; ctx.setLineDash([4, 3]); path(ref); ctx.setLineDash([]); }
    series.forEach(function (p) {
      var r = p[0];
      ctx.strokeStyle = r.colour; ctx.lineWidth = 1.5; path(p[1]); ctx.lineWidth = 1;
      Object.keys(r.failures).forEach(function (m) {
        var ft = r.failures[m];
        if (ft === null) return;
        var k = ft / S.dt;
        ctx.strokeStyle = r.colour; ctx.setLineDash([2, 2]); ctx.beginPath(); ctx.moveTo(tx(k), top); ctx.lineTo(tx(k), h - bottom); ctx.stroke(); ctx.setLineDash([]);
        ctx.fillStyle = r.colour; ctx.fillText(m, tx(k) + 2, top + 9 + 10 * r.i);
      });
    });
    ctx.strokeStyle = "#000"; ctx.lineWidth = 1.5; ctx.beginPath(); ctx.moveTo(tx(t), top - 4); ctx.lineTo(tx(t), h - bottom + 2); ctx.stroke(); ctx.lineWidth = 1;
    drawn.cursor = tx(t);
    ctx.fillStyle = "#555"; ctx.fillText("0 s", left, h - 2); ctx.fillText(((frames - 1) * S.dt).toFixed(1) + " s", w - right - 30, h - 2);
    tl.drawn = drawn;
  }

  // --- controls -------------------------------------------------------------------------------
  function drawAll() {
    panels.forEach(function (p) { draw(p, tick); });
    timelines.forEach(function (tl) { drawTimeline(tl, tick); });
    $("scrub").value = tick;
    $("clock").textContent = "tick " + tick + " / " + (frames - 1) + "  (" + (tick * S.dt).toFixed(1) + " s)";
  }
  var lastHash = null;
  function writeHash() {  // the address names this moment: copy it to share it
    var p = params();
    p.t = String(tick);
    p.z = $("zoom").value;
    if (shown.length !== runs.length || shown.some(function (r, k) { return r !== k; })) p.p = shown.join(","); else delete p.p;
    delete p.play;
    var text = "#" + Object.keys(p).map(function (k) { return p[k] === "" ? k : k + "=" + p[k]; }).join("&");
    if (text !== location.hash) { lastHash = text; history.replaceState(null, "", text); }
  }
  var lastWrite = 0;
  function seek(t) {
    tick = Math.max(0, Math.min(frames - 1, t | 0)); drawAll();
    var now = Date.now();  // while playing, at most 4 address updates a second (browsers throttle more)
    if (!timer || now - lastWrite > 250) { writeHash(); lastWrite = now; }
  }
  var timer = null, playUntil = null;
  function play() {
    if (timer) { clearInterval(timer); timer = null; $("play").innerHTML = "&#9654; play"; writeHash(); return; }
    if (tick >= frames - 1) tick = 0;
    $("play").innerHTML = "&#10074;&#10074; pause";
    timer = setInterval(function () {
      if (tick >= frames - 1 || (playUntil !== null && tick >= playUntil)) { playUntil = null; play(); return; }
      seek(tick + 1);
    }, 1000 * S.dt / +$("rate").value);
  }
  $("scrub").max = Math.max(0, frames - 1);
  $("scrub").addEventListener("input", function () { seek(+$("scrub").value); });
  $("play").addEventListener("click", play);
  $("back").addEventListener("click", function () { seek(tick - 10); });
  $("fwd").addEventListener("click", function () { seek(tick + 10); });
  $("rate").addEventListener("change", function () { if (timer) { play(); play(); } });
  $("follow").addEventListener("change", drawAll);
  $("zoom").addEventListener("input", function () { drawAll(); writeHash(); });
  document.addEventListener("keydown", function (e) {
    var tag = e.target.tagName;
    if (tag === "SELECT" || tag === "TEXTAREA" || (tag === "INPUT" && e.target.type !== "range" && e.target.type !== "checkbox")) return;
    if (e.target.id === "zoom" && (e.key === "ArrowRight" || e.key === "ArrowLeft")) return;  // the zoom slider zooms
    // a focused range input would also move itself by one step (its default action) and fire
    // "input": two ticks per press; preventDefault keeps it to ours
    if (e.key === " ") { e.preventDefault(); play(); }
    if (e.key === "ArrowRight") { e.preventDefault(); seek(tick + 1); }
    if (e.key === "ArrowLeft") { e.preventDefault(); seek(tick - 1); }
  });
  function applyHash() {
    var p = params(), t = tickOf(p.t);
    if (p.z && +p.z > 0) $("zoom").value = p.z;
    if (p.rate && $("rate").querySelector("option[value='" + p.rate + "']")) $("rate").value = p.rate;
    return t;
  }
  function autoplay(p) {  // &play (to the end) or &play=K / &play=Ss (then pause): for headless screenshots
    if (p.play === undefined) return;
    playUntil = p.play === "" || p.play === "1" ? null : tickOf(p.play);
    if (!timer) play();
  }
  window.addEventListener("hashchange", function () {
    if (location.hash === lastHash) return;
    var p = params(), t = applyHash();  // (seeking rewrites the address, without play)
    if (t !== null) seek(t); else drawAll();
    autoplay(p);
  });
  var start = applyHash();
  buildPanels();
  seek(start === null ? 0 : start);
  window.VIEWER_FIRST_DRAW_MS = performance.now();  // since navigation start: the load time in docs/viewer.md
  autoplay(P);
  window.VIEWER = {frames: frames, seek: seek, runs: runs.length, get tick() { return tick; },
                   get playing() { return !!timer; }, get shown() { return shown.slice(); },
                   panels: function () { return panels.map(function (p) { var r = p.div.getBoundingClientRect(); return {label: p.run.label, colour: p.run.colour, left: r.left, top: r.top, width: r.width, canvas: p.canvas.width}; }); },
                   pixels: function (k) { var p = panels[k], img = p.ctx.getImageData(0, 0, p.canvas.width, p.canvas.height).data; return Array.prototype.slice.call(img); },
                   layer: function (name, on) { document.querySelector("#layers input[data-layer='" + name + "']").checked = on; layers[name] = on; drawAll(); },
                   timelines: function () { return timelines.map(function (tl) { return tl.drawn; }); },
                   marks: function () { return runs.map(function (r) { return r.marks; }); },
                   parties: function () { partiesDrawn = 0; drawAll(); return partiesDrawn; }};

  // --- self-test (the browser test opens the page with #selftest) ------------------------------
  if (/selftest/.test(location.hash)) {
    var drawn = 0, errors = window.VIEWER_ERRORS.slice();
    try { for (var f = 0; f < frames; f++) { seek(f); drawn++; } } catch (e) { errors.push(String(e)); }
    seek(start !== null ? start : Math.floor(frames / 2));
    var nonblank = panels.map(function (p) {
      var img = p.ctx.getImageData(0, 0, p.canvas.width, p.canvas.height).data, n = 0;
      for (var q = 0; q < img.length; q += 4) if (img[q] !== 244 || img[q + 1] !== 244 || img[q + 2] !== 240) n++;
      return n / (p.canvas.width * p.canvas.height);
    });
    var ticks = runs.map(function (r) { return r.x ? r.x.length : 0; });
    $("selftest").textContent = JSON.stringify({ok: errors.length === 0 && drawn === frames, frames: frames, drawn: drawn,
      ticks: ticks, panels: panels.length, nonblank: nonblank, errors: errors});
  }
})();
