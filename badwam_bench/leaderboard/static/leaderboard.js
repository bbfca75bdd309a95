(function () {
  "use strict";
  function sortValue(cell) {
    var v = cell.getAttribute("data-sort");
    if (v === null) { v = cell.textContent.trim(); }
    var n = Number(v);
    return (v !== "" && isFinite(n)) ? {num: true, v: n} : {num: false, v: v.toLowerCase()};
  }
  function compare(a, b) {
    if (a.num && b.num) { return a.v - b.v; }
    if (a.num !== b.num) { return a.num ? -1 : 1; }
    return a.v < b.v ? -1 : (a.v > b.v ? 1 : 0);
  }
  function sortBy(table, th) {
    var index = Array.prototype.indexOf.call(th.parentNode.cells, th);
    var dir = th.getAttribute("aria-sort") === "ascending" ? -1 : 1;
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.forEach(function (row, i) { row.__order = i; });
    rows.sort(function (r1, r2) {
      var c = compare(sortValue(r1.cells[index]), sortValue(r2.cells[index]));
      return c !== 0 ? dir * c : r1.__order - r2.__order;
    });
    rows.forEach(function (row) { body.appendChild(row); });
    Array.prototype.forEach.call(th.parentNode.cells, function (h) { h.removeAttribute("aria-sort"); });
    th.setAttribute("aria-sort", dir === 1 ? "ascending" : "descending");
  }
  document.querySelectorAll("table.sortable").forEach(function (table) {
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th) {
      th.tabIndex = 0;
      th.addEventListener("click", function () { sortBy(table, th); });
      th.addEventListener("keydown", function (e) {
        if (e.key === "Enter" || e.key === " ") { e.preventDefault(); sortBy(table, th); }
      });
    });
  });
  var data = document.getElementById("leaderboard-data");
  var link = document.getElementById("download-data");
  if (data && link && window.Blob && window.URL) {
    var parsed = JSON.parse(data.textContent);
    link.href = URL.createObjectURL(new Blob([JSON.stringify(parsed, null, 2)], {type: "application/json"}));
    link.textContent = "Download the " + parsed.submissions.length + " submissions (JSON)";
  }
})();
