// The scenario page of the run viewer: animated bird's-eye replays (one panel per planner,
// synchronised), plans, agents' futures, lights, MBAPPE tree, failure markers, timelines.
// Data: window.SCENARIO (reports/viewer/data.py): integer decimetres relative to the origin,
// delta-encoded; headings in degrees.
"use strict";
(function () {
  var S = window.SCENARIO;
  var COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b"];
  var KIND_COLOURS = ["#7d8fa6", "#8e44ad", "#c0392b", "#555555"];  // vehicle, bicycle, pedestrian, static
  var LANE_STYLE = [["#c9c9c9", 1], ["#d3d3d3", 1], ["#e6e0d2", 1], ["#eeeeee", 1], ["#dfe8d8", 1]];
  var BOUNDS = {lon_accel: [-4.05, 2.40], lat_accel: [-4.89, 4.89], lon_jerk: [-4.13, 4.13], yaw_rate: [-0.95, 0.95],
                yaw_accel: [-1.93, 1.93]};
  var SIGNALS = [["speed", "speed (m/s)"], ["lon_accel", "longitudinal acceleration (m/s²)"],
                 ["lat_accel", "lateral acceleration v·yaw rate (m/s²)"], ["lon_jerk", "longitudinal jerk (m/s³)"],
                 ["yaw_rate", "yaw rate (rad/s)"], ["yaw_accel", "yaw acceleration (rad/s²)"]];
  var FAIL_LABEL = {NC: "at-fault collision", DAC: "off the drivable area", DDC: "wrong way", TTC: "TTC < 0.95 s",
                    SLC: "over the speed limit", C: "comfort bound left"};
  function $(id) { return document.getElementById(id); }
  function esc(s) { return String(s).replace(/[&<>"]/g, function (c) { return {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c]; }); }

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
             failures: r.failures, details: r.details, colour: COLOURS[i % COLOURS.length], signals: r.signals || {}};
    if (r.ego) {
      o.x = undelta(r.ego.x); o.y = undelta(r.ego.y); o.h = r.ego.h; o.v = r.ego.v; o.size = r.size;
      o.agents = agentsOf(r.agents); o.lights = lightsOf(r.lights);
      o.plans = r.plans; o.pred = r.pred; o.tree = r.tree;
    }
    return o;
  });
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
  var shown = runs.slice(0, 2).map(function (r) { return r.i; });
  var panels = [];
  function buildPanels() {
    $("panels").innerHTML = "";
    panels = shown.map(function (ri, k) {
      var run = runs[ri];
      var div = document.createElement("div"); div.className = "panel";
      var width = shown.length > 1 ? 620 : 900;
      div.style.width = (width + 2) + "px";  // long failure notes wrap instead of widening the panel
      div.innerHTML = "<h3 style='color:" + run.colour + "'>" + esc(run.label) + "</h3>";
      var canvas = document.createElement("canvas"); canvas.width = width; canvas.height = 480;
      div.appendChild(canvas);
      var fails = document.createElement("div"); fails.className = "fails";
      var text = run.status === "unreadable" ? "<b>" + esc(run.error) + "</b> " :
        run.status !== "ok" ? "<b>run failed:</b> " + esc(run.error) + " " : "";
      Object.keys(run.failures).forEach(function (m) {
        var t = run.failures[m];
        if (t !== null) text += "<button data-t='" + Math.round(t / S.dt) + "'>" + m + " at " + t.toFixed(1) + " s</button>";
      });
      var d = run.details || {};
      if (run.metrics && run.metrics.EMP === 0) {
        text += " <b>EMP 0</b>: no progress along the expert route (" + (d.ego_progress_m === null || d.ego_progress_m === undefined ? "?" : d.ego_progress_m.toFixed(1)) +
          " m of the expert's " + (d.expert_progress_m === null || d.expert_progress_m === undefined ? "?" : d.expert_progress_m.toFixed(1)) + " m)";
      }
      if (!text) text = "no metric failed";
      if (run.details && run.details.collision_class) text += " <span class='note'>collision: " + esc(run.details.collision_class) + "</span>";
      if (run.details && run.details.comfort_failing_signals) text += " <span class='note'>comfort: " + esc(run.details.comfort_failing_signals) + "</span>";
      fails.innerHTML = "first failures: " + text;
      div.appendChild(fails);
      $("panels").appendChild(div);
      canvas.addEventListener("wheel", function (e) { e.preventDefault(); var z = $("zoom"); z.value = Math.max(1, Math.min(16, +z.value * (e.deltaY < 0 ? 1.15 : 0.87))); drawAll(); });
      return {run: run, canvas: canvas, ctx: canvas.getContext("2d"), k: k};
    });
    Array.prototype.forEach.call(document.querySelectorAll(".fails button"), function (b) {
      b.addEventListener("click", function () { seek(+b.getAttribute("data-t")); });
    });
  }
  // planner pickers (side by side: any two of the runs)
  if (runs.length > 2) {
    var pick = "";
    [0, 1].forEach(function (k) {
      pick += " panel " + (k + 1) + " <select data-k='" + k + "'>" + runs.map(function (r) {
        return "<option value='" + r.i + "'" + (r.i === shown[k] ? " selected" : "") + ">" + esc(r.label) + "</option>";
      }).join("") + "</select>";
    });
    $("pickers").innerHTML = pick;
    Array.prototype.forEach.call(document.querySelectorAll("#pickers select"), function (sel) {
      sel.addEventListener("change", function () { shown[+sel.getAttribute("data-k")] = +sel.value; buildPanels(); drawAll(); });
    });
  }
  $("legend").innerHTML = [["#2ca02c", "expert (logged ego) path and pose"], ["#7d8fa6", "vehicle"], ["#8e44ad", "bicycle"],
    ["#c0392b", "pedestrian"], ["#555555", "static object"], ["#000", "agents' futures: the planner's forecast at 1-3 s, or 3 s at constant velocity (dashed) when the planner records none"],
    ["#d62728", "× first failing frame of a metric"]].map(function (p) {
    return "<span><span class='sw' style='background:" + p[0] + "'></span>" + p[1] + "</span>";
  }).join("");

  // --- drawing --------------------------------------------------------------------------------
  var tick = 0;
  function view(panel) {
    var run = panel.run, scale = +$("zoom").value, cx, cy;
    if ($("follow").checked && run.x && !isNaN(run.x[Math.min(tick, run.x.length - 1)])) {
      var i = Math.min(tick, run.x.length - 1); cx = run.x[i]; cy = run.y[i];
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
      poly(ctx, v, expert[0], expert[1], false); ctx.strokeStyle = "rgba(44,160,44,0.8)"; ctx.lineWidth = 2; ctx.stroke(); ctx.lineWidth = 1;
    }
    if (!run.x) { ctx.fillStyle = "#a00"; ctx.fillText("no history stored for this run", 10, 20); return; }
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
    });
    // MBAPPE tree
    var tree = layers.tree && run.tree && run.tree[t];
    if (tree) {
      var parents = tree[0], tx = tree[1], ty = tree[2], visits = tree[3], top = Math.max.apply(null, visits.slice(1).concat([1]));
      for (var n = 1; n < parents.length; n++) {
        var pi = parents[n];
        if (pi < 0) continue;
        ctx.beginPath(); ctx.moveTo(X(v, tx[pi] / 10), Y(v, ty[pi] / 10)); ctx.lineTo(X(v, tx[n] / 10), Y(v, ty[n] / 10));
        ctx.strokeStyle = "rgba(148,103,189," + (0.15 + 0.85 * Math.sqrt(visits[n] / top)).toFixed(2) + ")"; ctx.stroke();
      }
    }
    // expert pose, plan, ego
    var L = run.size[0], W = run.size[1];
    if (layers.expert && expert && t < expert[0].length && !isNaN(expert[0][t])) {
      var eh = t + 1 < expert[0].length ? Math.atan2(expert[1][t + 1] - expert[1][t], expert[0][t + 1] - expert[0][t]) * 180 / Math.PI : run.h[i];
      if (t + 1 < expert[0].length && Math.hypot(expert[1][t + 1] - expert[1][t], expert[0][t + 1] - expert[0][t]) < 0.02) eh = run.h[i];
      ctx.setLineDash([4, 3]); box(ctx, v, expert[0][t], expert[1][t], eh, L, W, null, "#2ca02c"); ctx.setLineDash([]);
    }
    var plan = layers.plan && planOf(run, Math.min(t, frames - 1));
    if (plan) {
      poly(ctx, v, plan[0], plan[1], false); ctx.strokeStyle = run.colour; ctx.lineWidth = 3; ctx.stroke(); ctx.lineWidth = 1;
      for (var pp = 0; pp < plan[0].length; pp += 2) { ctx.beginPath(); ctx.arc(X(v, plan[0][pp]), Y(v, plan[1][pp]), 2.5, 0, 6.3); ctx.fillStyle = run.colour; ctx.fill(); }
    }
    box(ctx, v, run.x[i], run.y[i], run.h[i], L, W, run.colour, "#000");
    // failure markers: the ego's position at each metric's first failing frame
    if (layers.marks) Object.keys(run.failures).forEach(function (m) {
      var ft = run.failures[m];
      if (ft === null) return;
      var k = Math.min(Math.round(ft / S.dt), run.x.length - 1), mx = X(v, run.x[k]), my = Y(v, run.y[k]);
      var now = Math.abs(k - t) <= 2;
      ctx.strokeStyle = "#d62728"; ctx.lineWidth = now ? 3 : 2;
      ctx.beginPath(); ctx.moveTo(mx - 6, my - 6); ctx.lineTo(mx + 6, my + 6); ctx.moveTo(mx + 6, my - 6); ctx.lineTo(mx - 6, my + 6); ctx.stroke();
      ctx.lineWidth = 1; ctx.fillStyle = "#d62728"; ctx.font = (now ? "bold " : "") + "12px sans-serif"; ctx.fillText(m, mx + 8, my - 8);
    });
    // header text
    ctx.fillStyle = "#000"; ctx.font = "12px sans-serif";
    var text = "t = " + (t * S.dt).toFixed(1) + " s   v = " + (run.v[i] !== undefined ? run.v[i].toFixed(1) : "?") + " m/s";
    if (t >= run.x.length) text += "   (the run stopped at tick " + (run.x.length - 1) + ")";
    ctx.fillText(text, 8, 16);
    var active = Object.keys(run.failures).filter(function (m) { return run.failures[m] !== null && run.failures[m] <= t * S.dt + 1e-6; });
    if (active.length) { ctx.fillStyle = "#d62728"; ctx.fillText("failed so far: " + active.map(function (m) { return m + " (" + FAIL_LABEL[m] + ")"; }).join(", "), 8, 32); }
  }

  // --- timelines ------------------------------------------------------------------------------
  var timelines = [];
  SIGNALS.forEach(function (sig) {
    var any = runs.some(function (r) { return r.signals[sig[0]] && r.signals[sig[0]].length; });
    if (!any) return;
    var c = document.createElement("canvas"); c.width = 1240; c.height = 110;
    $("timelines").appendChild(c);
    c.addEventListener("click", function (e) {
      var r = c.getBoundingClientRect();
      seek(Math.round((e.clientX - r.left - 60) / (c.width - 70) * (frames - 1)));
    });
    timelines.push({key: sig[0], label: sig[1], canvas: c, ctx: c.getContext("2d")});
  });
  function drawTimeline(tl, t) {
    var ctx = tl.ctx, w = tl.canvas.width, h = tl.canvas.height, left = 60, right = 10, top = 16, bottom = 14;
    ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, w, h);
    var lo = Infinity, hi = -Infinity, series = [];
    runs.forEach(function (r) { var s = r.signals[tl.key]; if (s) { series.push([r, s]); s.forEach(function (v) { lo = Math.min(lo, v); hi = Math.max(hi, v); }); } });
    if (tl.key === "speed" && S.expert_speed) { S.expert_speed.forEach(function (v) { lo = Math.min(lo, v); hi = Math.max(hi, v); }); }
    var bound = BOUNDS[tl.key];
    if (bound) { lo = Math.min(lo, bound[0] * 1.1); hi = Math.max(hi, bound[1] * 1.1); }
    if (!(hi > lo)) { hi = lo + 1; }
    function tx(k) { return left + k / Math.max(1, frames - 1) * (w - left - right); }
    function ty(val) { return top + (hi - val) / (hi - lo) * (h - top - bottom); }
    ctx.strokeStyle = "#eee"; ctx.beginPath(); ctx.moveTo(left, ty(0)); ctx.lineTo(w - right, ty(0)); ctx.stroke();
    ctx.fillStyle = "#333"; ctx.font = "11px sans-serif"; ctx.fillText(tl.label, left, 11);
    ctx.fillText(hi.toFixed(1), 4, top + 8); ctx.fillText(lo.toFixed(1), 4, h - bottom);
    if (bound) {
      ctx.setLineDash([5, 4]); ctx.strokeStyle = "#d62728";
      bound.forEach(function (b) { ctx.beginPath(); ctx.moveTo(left, ty(b)); ctx.lineTo(w - right, ty(b)); ctx.stroke(); });
      ctx.setLineDash([]);
    }
    if (tl.key === "speed" && S.expert_speed) {
      ctx.strokeStyle = "rgba(44,160,44,0.9)"; ctx.setLineDash([4, 3]); ctx.beginPath();
      S.expert_speed.forEach(function (val, k) { if (k === 0) ctx.moveTo(tx(k), ty(val)); else ctx.lineTo(tx(k), ty(val)); });
      ctx.stroke(); ctx.setLineDash([]);
    }
    series.forEach(function (p) {
      var r = p[0], s = p[1];
      ctx.strokeStyle = r.colour; ctx.lineWidth = 1.5; ctx.beginPath();
      s.forEach(function (val, k) { if (k === 0) ctx.moveTo(tx(k), ty(val)); else ctx.lineTo(tx(k), ty(val)); });
      ctx.stroke(); ctx.lineWidth = 1;
      Object.keys(r.failures).forEach(function (m) {
        var ft = r.failures[m];
        if (ft === null) return;
        var k = ft / S.dt;
        ctx.strokeStyle = r.colour; ctx.setLineDash([2, 2]); ctx.beginPath(); ctx.moveTo(tx(k), top); ctx.lineTo(tx(k), h - bottom); ctx.stroke(); ctx.setLineDash([]);
        ctx.fillStyle = r.colour; ctx.fillText(m, tx(k) + 2, top + 9 + 10 * r.i);
      });
    });
    ctx.strokeStyle = "#000"; ctx.beginPath(); ctx.moveTo(tx(t), top - 4); ctx.lineTo(tx(t), h - bottom + 2); ctx.stroke();
    ctx.fillStyle = "#555"; ctx.fillText("0 s", left, h - 2); ctx.fillText(((frames - 1) * S.dt).toFixed(1) + " s", w - right - 30, h - 2);
  }

  // --- controls -------------------------------------------------------------------------------
  function drawAll() {
    panels.forEach(function (p) { draw(p, tick); });
    timelines.forEach(function (tl) { drawTimeline(tl, tick); });
    $("scrub").value = tick;
    $("clock").textContent = "tick " + tick + " / " + (frames - 1) + "  (" + (tick * S.dt).toFixed(1) + " s)";
  }
  function seek(t) { tick = Math.max(0, Math.min(frames - 1, t | 0)); drawAll(); }
  var timer = null;
  function play() {
    if (timer) { clearInterval(timer); timer = null; $("play").innerHTML = "&#9654; play"; return; }
    if (tick >= frames - 1) tick = 0;
    $("play").innerHTML = "&#10074;&#10074; pause";
    timer = setInterval(function () {
      if (tick >= frames - 1) { play(); return; }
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
  $("zoom").addEventListener("input", drawAll);
  document.addEventListener("keydown", function (e) {
    if (e.target.tagName === "INPUT" && e.target.type !== "range" && e.target.type !== "checkbox") return;
    if (e.key === " ") { e.preventDefault(); play(); }
    if (e.key === "ArrowRight") seek(tick + 1);
    if (e.key === "ArrowLeft") seek(tick - 1);
  });
  var zoom = /[#&]z=([\d.]+)/.exec(location.hash);  // #t=K&z=ZOOM: open at tick K, ZOOM px per m
  if (zoom) $("zoom").value = zoom[1];
  buildPanels();
  var start = /[#&]t=(\d+)/.exec(location.hash);
  seek(start ? +start[1] : 0);
  window.VIEWER = {frames: frames, seek: seek, runs: runs.length, get tick() { return tick; }};

  // --- self-test (the browser test opens the page with #selftest) ------------------------------
  if (/selftest/.test(location.hash)) {
    var drawn = 0, errors = window.VIEWER_ERRORS.slice();
    try { for (var f = 0; f < frames; f++) { seek(f); drawn++; } } catch (e) { errors.push(String(e)); }
    seek(start ? +start[1] : Math.floor(frames / 2));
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
