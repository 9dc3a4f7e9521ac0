// The index of the run viewer: one row per scenario, score and metrics (x100) per planner.
"use strict";
(function () {
  var D = window.INDEX;
  var METRICS = ["NC", "DAC", "DDC", "EMP", "EP", "TTC", "SLC", "C"];
  var sortKey = null, sortDir = 1;
  function $(id) { return document.getElementById(id); }
  function fmt(v, digits) { return v === null || v === undefined ? "" : (100 * v).toFixed(digits); }
  function esc(s) { return String(s).replace(/[&<>"]/g, function (c) { return {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c]; }); }
  function cls(v) { return v === null || v === undefined ? "" : (v <= 0 ? "zero" : (v < 1 ? "part" : "")); }

  $("runs").textContent = "Runs: " + D.runs.join(", ") + " (generated " + D.generated + ")";
  var s = "<table><tr><th class='l'>config</th><th>n</th><th>ok</th><th>failed</th><th>CR</th><th>DA</th><th>EP</th><th>Score</th>";
  METRICS.filter(function (m) { return m !== "EP"; }).forEach(function (m) { s += "<th>" + m + "</th>"; });
  s += "</tr>";
  D.summary.forEach(function (r) {
    s += "<tr><td class='l'>" + esc(r.config) + "</td><td>" + r.n + "</td><td>" + r.ok + "</td><td>" + r.failed + "</td>";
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

  var columns = [{key: "id", label: "scenario", l: true}, {key: "type", label: "type", l: true}, {key: "map", label: "map", l: true}];
  D.configs.forEach(function (c, ci) {
    columns.push({key: "score", config: c, label: "Score", ci: ci});
    METRICS.forEach(function (m) { columns.push({key: m, config: c, label: m, ci: ci}); });
  });
  columns.push({key: "errors", label: "errors", l: true});

  var head = "<tr><th class='l' colspan='3'></th>";
  D.configs.forEach(function (c) { head += "<th colspan='" + (1 + METRICS.length) + "' class='l'>" + esc(c) + "</th>"; });
  head += "<th></th></tr><tr>";
  columns.forEach(function (col, i) { head += "<th data-col='" + i + "' class='" + (col.l ? "l" : "") + "'>" + col.label + "</th>"; });
  document.querySelector("#scenarios thead").innerHTML = head + "</tr>";

  function value(row, col) {
    if (!col.config) {
      if (col.key === "errors") return D.configs.map(function (c) { return row.cells[c] ? row.cells[c].error : ""; }).join(" ");
      return row[col.key];
    }
    var cell = row.cells[col.config];
    if (!cell) return null;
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
        if (col.key === "id") h += "<td class='l'><a href='" + esc(row.href) + "'>" + esc(v) + "</a></td>";
        else if (col.key === "errors") h += "<td class='err'>" + esc(v) + "</td>";
        else if (col.l) h += "<td class='l'>" + esc(v) + "</td>";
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
  $("f-text").addEventListener("input", render);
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
})();
