/* imukin report: draws every figure of the data block with plotly.js (inlined above) and plays the
   3-D model. Sets document.body.dataset.ready = "1" when every plot has drawn ("error" on a failure). */
(function () {
  "use strict";
  var D = JSON.parse(document.getElementById("imukin-data").textContent);
  var config = { displaylogo: false, responsive: true };
  var api = { figures: D.figures.map(function (f) { return f.id; }), frame: 0, frames: 0 };
  window.imukinReport = api;

  function lines3d(A, k) {
    var p = A.points[k], seg = { x: [], y: [], z: [] }, jo = { x: [], y: [], z: [] };
    var ax = [{ x: [], y: [], z: [] }, { x: [], y: [], z: [] }, { x: [], y: [], z: [] }];
    function put(t, i) { t.x.push(p[3 * i]); t.y.push(p[3 * i + 1]); t.z.push(p[3 * i + 2]); }
    function gap(t) { t.x.push(null); t.y.push(null); t.z.push(null); }
    A.segments.forEach(function (s) { put(seg, s[0]); put(seg, s[1]); gap(seg); });
    A.joints.forEach(function (j) { put(jo, j); });
    A.imu_points.forEach(function (q) { for (var a = 0; a < 3; a++) { put(ax[a], q[0]); put(ax[a], q[a + 1]); gap(ax[a]); } });
    var mk = { x: [], y: [], z: [] };
    (A.marker_points || []).forEach(function (i) { put(mk, i); });
    return [seg, jo, ax[0], ax[1], ax[2], mk];
  }

  function setupView(A) {
    var div = document.getElementById("view3d");
    var tr = lines3d(A, 0);
    var style = [
      { mode: "lines", name: "segments", line: { color: "#555", width: 7 } },
      { mode: "markers", name: "joints", marker: { color: "#1f3b57", size: 4 } },
      { mode: "lines", name: "IMU x", line: { color: "#d62728", width: 4 } },
      { mode: "lines", name: "IMU y", line: { color: "#2ca02c", width: 4 } },
      { mode: "lines", name: "IMU z", line: { color: "#1f77b4", width: 4 } },
      { mode: "markers", name: "markers", marker: { color: "#ff7f0e", size: 3 } }];
    var data = tr.map(function (t, i) {
      return Object.assign({ type: "scatter3d", x: t.x, y: t.y, z: t.z, hoverinfo: "skip",
        showlegend: t.x.length > 0 }, style[i]);
    });
    var r = A.ranges, ext = [r[0][1] - r[0][0], r[1][1] - r[1][0], r[2][1] - r[2][0]], m = Math.max.apply(null, ext);
    var layout = {
      margin: { l: 0, r: 0, t: 0, b: 0 }, uirevision: "keep", showlegend: true, legend: { x: 0, y: 1 },
      scene: {
        xaxis: { range: r[0], title: { text: "forward [m]" } }, yaxis: { range: r[1], title: { text: "left [m]" } },
        zaxis: { range: r[2], title: { text: "up [m]" } }, aspectmode: "manual",
        aspectratio: { x: ext[0] / m * 1.5, y: ext[1] / m * 1.5, z: ext[2] / m * 1.5 },
        camera: { eye: { x: 1.2, y: -1.35, z: 0.45 }, up: { x: 0, y: 0, z: 1 } }
      }
    };
    var play = document.getElementById("play"), speed = document.getElementById("speed");
    var scrub = document.getElementById("scrub"), clock = document.getElementById("clock");
    var n = A.t.length, t0 = A.t[0], T = A.t[n - 1] - t0, playing = false, last = null, cur = 0, busy = false;
    api.frames = n;
    function index(s) {   // last frame at or before trial time t0 + s
      var lo = 0, hi = n - 1;
      while (lo < hi) { var mid = (lo + hi + 1) >> 1; if (A.t[mid] - t0 <= s) lo = mid; else hi = mid - 1; }
      return lo;
    }
    function show(k) {
      if (k === api.frame || busy) return;
      busy = api.busy = true;
      var t = lines3d(A, k);
      api.frame = k; scrub.value = k; clock.textContent = A.t[k].toFixed(2) + " s";
      Plotly.restyle(div, { x: t.map(function (a) { return a.x; }), y: t.map(function (a) { return a.y; }),
        z: t.map(function (a) { return a.z; }) }, [0, 1, 2, 3, 4, 5]).then(function () { busy = api.busy = false; },
        function (e) { busy = api.busy = false; console.error(e); });
    }
    function tick(ts) {
      if (!playing) return;
      if (last !== null) { cur += (ts - last) / 1000 * parseFloat(speed.value); if (cur > T) cur = T > 0 ? cur % T : 0; }
      last = ts; show(index(cur));
      requestAnimationFrame(tick);
    }
    play.addEventListener("click", function () {
      playing = !playing; last = null; play.textContent = playing ? "❚❚ pause" : "▶ play";
      api.playing = playing;
      if (playing) requestAnimationFrame(tick);
    });
    scrub.addEventListener("input", function () { var k = parseInt(scrub.value, 10); cur = A.t[k] - t0; show(k); });
    return Plotly.newPlot(div, data, layout, config);
  }

  // Figures are drawn when they come near the screen (a report has dozens; drawing them all at load
  // makes the page slow to open), all at once by api.drawAll() and before printing.
  var byId = {}, drawn = {};
  D.figures.forEach(function (f) { byId[f.id] = f; });
  function draw(id) {
    if (!drawn[id]) {
      var f = byId[id], div = document.getElementById(id);
      drawn[id] = Plotly.newPlot(div, f.data, f.layout, config).then(function () { div.dataset.drawn = "1"; },
        function (e) { div.dataset.drawn = "error"; console.error("imukin report: " + id + ": " + e); });
    }
    return drawn[id];
  }
  api.drawAll = function () { return Promise.all(api.figures.map(draw)); };
  if ("IntersectionObserver" in window) {
    var io = new IntersectionObserver(function (es) {
      es.forEach(function (e) { if (e.isIntersecting) { io.unobserve(e.target); draw(e.target.id); } });
    }, { rootMargin: "800px 0px" });
    api.figures.forEach(function (id) { io.observe(document.getElementById(id)); });
  } else {
    api.drawAll();
  }
  window.addEventListener("beforeprint", api.drawAll);
  var view = D.anim ? setupView(D.anim) : Promise.resolve();
  view.then(function () { document.getElementById("view3d").dataset.drawn = "1"; document.body.dataset.ready = "1"; },
    function (e) { document.body.dataset.ready = "error"; console.error("imukin report: 3-D view: " + e); });
})();
