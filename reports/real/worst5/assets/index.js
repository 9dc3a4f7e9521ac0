// The index of the run viewer: one row per scenario, score and metrics (x100) per planner.
"use strict";
(function () {
  var D = window.INDEX;
  var METRICS = ["NC", "DAC", "DDC", "EMP", "EP", "TTC", "SLC", "C"];
  var TITLES = {  // what each abbreviation means (a header's hover text)
    NC: "NC: no ego at-fault collisions (multiplier: 0 with an at-fault collision with a vehicle or a VRU, 0.5 with one object)",
    DAC: "DAC: drivable area compliance (multiplier: 0 when the ego leaves the drivable area)",
    DDC: "DDC: driving direction compliance (multiplier: 0 beyond 6 m against the traffic, 0.5 beyond 2 m)",
    EMP: "EMP: ego is making progress (multiplier: 0 below 20 % of the expert's progress)",
    EP: "EP: ego progress along the expert route (ratio to the expert's, weight 5)",
    TTC: "TTC: time to collision within bound (0 when TTC < 0.95 s at any frame, weight 5)",
    SLC: "SLC: speed limit compliance (weight 4)",
    C: "C: ego is comfortable (accelerations, jerk, yaw rate and acceleration in bounds, weight 2)",
    CR: "CR: share of scenarios with an at-fault collision (x100)", DA: "DA: share of scenarios failing drivable area compliance (x100)",
    Score: "Score: nuPlan closed-loop score (x100): the multipliers times the weighted mean of EP, TTC, SLC, C",
    "Δ": "Δ: this configuration's score minus the first configuration's, per scenario (x100; empty where either has no score)",
    fails: "the metrics below 1 in this scenario (tick 'every metric' for one column each)",
    n: "n: scenarios", ok: "ok: scenarios that ran to the end", failed: "failed: scenarios whose run failed (they count 0)"};
  var COLOURS = D.colours || {};
  function th(label, attrs) { return "<th" + (attrs || "") + (TITLES[label] ? " title='" + esc(TITLES[label]) + "'" : "") + ">" + label + "</th>"; }
  var sortKey = null, sortDir = 1;
  function $(id) { return document.getElementById(id); }
  function fmt(v, digits) { return v === null || v === undefined ? "" : (100 * v).toFixed(digits); }
  function esc(s) { return String(s).replace(/[&<>"']/g, function (c) { return {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}[c]; }); }
  function swatch(c) { return COLOURS[c] ? "<span class='sw' style='background:" + COLOURS[c] + "'></span>" : ""; }
  function cls(v) { return v === null || v === undefined ? "" : (v <= 0 ? "zero" : (v < 1 ? "part" : "")); }

  $("runs").textContent = "Runs: " + D.runs.join(", ") + " (generated " + D.generated + ")";
  var s = "<table><tr><th class='l'>config</th>" + ["n", "ok", "failed", "CR", "DA", "EP", "Score"].map(function (k) { return th(k); }).join("");
  METRICS.filter(function (m) { return m !== "EP"; }).forEach(function (m) { s += th(m); });
  s += "</tr>";
  D.summary.forEach(function (r) {
    s += "<tr><td class='l'>" + swatch(r.config) + esc(r.config) + "</td><td>" + r.n + "</td><td>" + r.ok + "</td><td>" + r.failed + "</td>";
    ["CR", "DA", "EP", "Score", "NC", "DAC", "DDC", "EMP", "TTC", "SLC", "C"].forEach(function (k) {
      s += "<td>" + (r[k] === null || r[k] === undefined ? "" : r[k].toFixed(1)) + "</td>";
    });
    s += "</tr>";
  });
  $("summary").innerHTML = s + "</table>";

  var types = {};
  D.rows.forEach(function (r) { types[r.type] = (types[r.type] || 0) + 1; });
  Object.keys(types).sort().forEach(function (t) {
    var o = document.createElement("option"); o.value = t; o.textContent = t + " (" + types[t] + ")"; $("f-type").appendChild(o);
  });
  D.configs.forEach(function (c) { var o = document.createElement("option"); o.value = c; o.textContent = c; $("f-config").appendChild(o); });

  // compact by default (per configuration: the score and the metrics below 1), so that three
  // configurations fit a 1280 px window; "every metric" adds one column per metric
  var columns = [];
  function buildColumns() {
    var all = $("f-all").checked;
    columns = [{key: "id", label: "scenario", l: true}, {key: "type", label: "type", l: true}, {key: "map", label: "map", l: true}];
    D.configs.forEach(function (c, ci) {
      columns.push({key: "score", config: c, label: "Score", ci: ci});
      if (ci > 0) columns.push({key: "delta", config: c, label: "Δ", ci: ci});  // minus the first configuration
      if (all) METRICS.forEach(function (m) { columns.push({key: m, config: c, label: m, ci: ci}); });
      else columns.push({key: "fails", config: c, label: "fails", ci: ci, l: true});
    });
    columns.push({key: "errors", label: "errors", l: true});
    var per = all ? 1 + METRICS.length : 2;
    var head = "<tr><th class='l' colspan='3'></th>";
    D.configs.forEach(function (c, ci) { head += "<th colspan='" + (per + (ci > 0 ? 1 : 0)) + "' class='l cfg' title='" + esc(c) + "'>" + swatch(c) + esc(c) + "</th>"; });
    head += "<th></th></tr><tr>";
    columns.forEach(function (col, i) { head += th(col.label, " data-col='" + i + "' class='" + (col.l ? "l" : "") + "'"); });
    document.querySelector("#scenarios thead").innerHTML = head + "</tr>";
  }
  buildColumns();

  function value(row, col) {
    if (!col.config) {
      if (col.key === "errors") return D.configs.map(function (c) { return row.cells[c] ? row.cells[c].error : ""; }).join(" ");
      return row[col.key];
    }
    var cell = row.cells[col.config];
    if (!cell) return null;
    if (col.key === "delta") {
      var base = row.cells[D.configs[0]];
      if (!base || base.score === null || cell.score === null) return null;
      var d = cell.score - base.score;
      return Math.abs(d) < 1e-9 ? 0 : d;
    }
    if (col.key === "fails") return cell.status !== "ok" ? "run failed" : METRICS.filter(function (m) { return cell.m[m] !== null && cell.m[m] < 1; }).join(" ");
    return col.key === "score" ? cell.score : cell.m[col.key];
  }

  function keep(row) {
    if ($("f-type").value && row.type !== $("f-type").value) return false;
    var text = $("f-text").value.toLowerCase();
    if (text && (row.id + " " + row.map).toLowerCase().indexOf(text) < 0) return false;
    var cell = row.cells[$("f-config").value];
    var flags = ["f-failed", "f-da", "f-cr", "f-ttc", "f-c", "f-below"].filter(function (f) { return $(f).checked; });
    if (!flags.length) return true;
    if (!cell) return false;
    return flags.every(function (f) {
      if (f === "f-failed") return cell.status !== "ok";
      if (f === "f-da") return cell.da;
      if (f === "f-cr") return cell.cr;
      if (f === "f-ttc") return cell.m.TTC !== null && cell.m.TTC < 1;
      if (f === "f-c") return cell.m.C !== null && cell.m.C < 1;
      return cell.score !== null && cell.score < 1;
    });
  }

  function render() {
    var rows = D.rows.filter(keep);
    if (sortKey !== null) {
      var col = columns[sortKey];
      rows.sort(function (a, b) {
        var x = value(a, col), y = value(b, col);
        if (x === y) return 0;
        if (x === null || x === undefined) return 1;
        if (y === null || y === undefined) return -1;
        return (x < y ? -1 : 1) * sortDir;
      });
    }
    var html = [];
    rows.forEach(function (row) {
      var failed = D.configs.some(function (c) { return row.cells[c] && row.cells[c].status !== "ok"; });
      var h = "<tr class='" + (failed ? "failed" : "") + "'>";
      columns.forEach(function (col) {
        var v = value(row, col);
        if (col.key === "id") h += "<td class='l id' title='" + esc(v) + "'><a href='" + esc(row.href) + "'>" + esc(v) + "</a></td>";
        else if (col.key === "errors") h += "<td class='err' title='" + esc(v) + "'>" + esc(v) + "</td>";
        else if (col.key === "fails") h += "<td class='l fl'>" + esc(v) + "</td>";
        else if (col.l) h += "<td class='l " + col.key + "' title='" + esc(v) + "'>" + esc(v) + "</td>";
        else if (col.key === "delta") {  // under 0.05 points reads 0.0 (no "-0.0"), uncoloured
          var small = v === null || Math.abs(100 * v) < 0.05;
          h += "<td class='delta " + (small ? "" : v < 0 ? "neg" : "pos") + "'>" +
            (v === null ? "" : small ? "0.0" : (v > 0 ? "+" : "") + fmt(v, 1)) + "</td>";
        }
        else h += "<td class='" + cls(v) + "'>" + fmt(v, col.key === "score" ? 1 : 0) + "</td>";
      });
      html.push(h + "</tr>");
    });
    document.querySelector("#scenarios tbody").innerHTML = html.join("");
    $("count").textContent = rows.length + " of " + D.rows.length + " scenarios";
    return rows.length;
  }

  document.querySelector("#scenarios thead").addEventListener("click", function (e) {
    var i = e.target.getAttribute("data-col");
    if (i === null) return;
    i = +i;
    sortDir = sortKey === i ? -sortDir : 1;
    sortKey = i;
    render();
  });
  ["f-type", "f-config", "f-failed", "f-da", "f-cr", "f-ttc", "f-c", "f-below"].forEach(function (id) { $(id).addEventListener("change", render); });
  $("f-all").addEventListener("change", function () { sortKey = null; buildColumns(); render(); });
  $("f-text").addEventListener("input", render);
  if (D.configs.length > 1) $("delta-note").textContent = " Δ: the configuration's score minus " + D.configs[0] + "'s (the first run folder), per scenario; click it to sort by the difference.";
  var shown = render();
  var selftest = {ok: window.VIEWER_ERRORS.length === 0, rows: document.querySelectorAll("#scenarios tbody tr").length,
                  scenarios: D.rows.length, shown: shown, configs: D.configs.length, errors: window.VIEWER_ERRORS};
  if (/selftest/.test(location.hash) && D.configs.length) {
    // sort by the first configuration's score through the header, as a click would, and read the cells back
    var header = document.querySelector("#scenarios thead th[data-col='3']");
    header.click();
    var cells = Array.prototype.map.call(document.querySelectorAll("#scenarios tbody tr"), function (tr) {
      var text = tr.children[3].textContent; return text === "" ? Infinity : +text;
    });
    selftest.sorted = cells.every(function (v, i) { return i === 0 || cells[i - 1] <= v; });
    header.click();
    sortKey = null; render();
    $("f-da").checked = true; selftest.filtered_da = render(); $("f-da").checked = false; render();
  }
  $("selftest").textContent = JSON.stringify(selftest);
  window.INDEX_VIEW = {render: render, columns: function () { return columns.length; }};
})();
