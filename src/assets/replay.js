// results/index.html: the replay page's script (inlined by src/replay.rs; no network).
//
// The data is the JSON in <script id="replay-data">: {columns, runs: [{name, description, ts,
// reference, u_max, du_max, theta1_dot_max, pulse, arm, pendulum, t, x: [4 arrays], u, tau2,
// tau2_hat, peak, cells}]}.
//
// Query string: ?run=NAME&t=SECONDS&paused=1&speed=2&cmp=1&window=3
//   run     the selected run (default: the first)
//   t       the start time [s]
//   paused  1: do not start playing (a headless screenshot shows exactly time t)
//   speed   playback speed factor
//   cmp     1: draw the partner run (NAME-seed, or NAME without -seed) beside the selected one
//   window  plot window: 0 for the whole run, or the first N seconds
//
// For tests the page writes, after every drawn frame, on <body>: data-ready="1", data-run,
// data-t, data-tip-x and data-tip-y (the selected run's pendulum tip on the 3D canvas, in
// canvas pixels), data-view-x and data-view-y (the canvas's top left corner on the page); and every uncaught error into <div id="errors" data-count="N">.
"use strict";

(function () {
  var errorsEl = document.getElementById("errors");
  var errorCount = 0;
  function reportError(msg) {
    errorCount += 1;
    errorsEl.setAttribute("data-count", String(errorCount));
    errorsEl.textContent += (errorsEl.textContent ? "\n" : "") + "error: " + msg;
  }
  window.onerror = function (msg, src, line, col) {
    reportError(msg + " (line " + line + ":" + col + ")");
    return false;
  };
  window.addEventListener("unhandledrejection", function (e) {
    reportError("unhandled rejection: " + (e.reason && e.reason.message ? e.reason.message : e.reason));
  });

  var DATA = JSON.parse(document.getElementById("replay-data").textContent);
  var runs = DATA.runs || [];
  var byName = {};
  runs.forEach(function (r) { byName[r.name] = r; });

  var query = {};
  location.search.replace(/^\?/, "").split("&").forEach(function (kv) {
    if (!kv) return;
    var i = kv.indexOf("=");
    var k = decodeURIComponent(i < 0 ? kv : kv.slice(0, i));
    query[k] = i < 0 ? "" : decodeURIComponent(kv.slice(i + 1).replace(/\+/g, " "));
  });

  var COLORS = { ours: "#1f77b4", partner: "#ff7f0e", ref: "#c81e1e", grid: "#e9ecf1", axis: "#9aa3b2", text: "#1d2330", muted: "#5b6475" };

  var state = {
    run: null,
    partner: null,
    t: 0,
    playing: false,
    speed: 1,
    compare: false,
    window: 0,
    last: null
  };

  // ----- DOM -----
  var sel = document.getElementById("run");
  var cmp = document.getElementById("cmp");
  var cmpLabel = document.getElementById("cmp-label");
  var playBtn = document.getElementById("play");
  var scrub = document.getElementById("scrub");
  var timeEl = document.getElementById("time");
  var speedSel = document.getElementById("speed");
  var windowSel = document.getElementById("window");
  var desc = document.getElementById("desc");
  var view = document.getElementById("view3d");
  var plots = document.getElementById("plots");

  function partnerName(name) {
    return /-seed$/.test(name) ? name.slice(0, -5) : name + "-seed";
  }

  function duration(r) {
    return r.t.length ? r.t[r.t.length - 1] + r.ts : 0;
  }

  // ----- summary table -----
  function buildTable() {
    var table = document.getElementById("summary");
    var head = document.createElement("tr");
    (DATA.columns || []).forEach(function (c) {
      var th = document.createElement("th");
      th.textContent = c;
      head.appendChild(th);
    });
    table.appendChild(head);
    runs.forEach(function (r) {
      var tr = document.createElement("tr");
      tr.className = "run";
      tr.setAttribute("data-run", r.name);
      (r.cells || [r.name]).forEach(function (c) {
        var td = document.createElement("td");
        td.textContent = c;
        tr.appendChild(td);
      });
      tr.addEventListener("click", function () { select(r.name); });
      table.appendChild(tr);
    });
  }

  function markTable() {
    var rows = document.querySelectorAll("#summary tr.run");
    for (var i = 0; i < rows.length; i++) {
      var n = rows[i].getAttribute("data-run");
      rows[i].className = "run" + (state.run && n === state.run.name ? " selected" : "") +
        (state.compare && state.partner && n === state.partner.name ? " partner" : "");
    }
  }

  // ----- sampling -----
  // Index i and fraction f with t_i <= t < t_{i+1}.
  function locate(r, t) {
    var n = r.t.length;
    if (n === 0) return { i: 0, f: 0 };
    if (t <= r.t[0]) return { i: 0, f: 0 };
    if (t >= r.t[n - 1]) return { i: n - 1, f: 0 };
    var lo = 0, hi = n - 1;
    while (hi - lo > 1) {
      var mid = (lo + hi) >> 1;
      if (r.t[mid] <= t) lo = mid; else hi = mid;
    }
    return { i: lo, f: (t - r.t[lo]) / (r.t[hi] - r.t[lo]) };
  }
  function stateAt(r, t) {
    var p = locate(r, t);
    var j = Math.min(p.i + 1, r.t.length - 1);
    var x = [];
    for (var k = 0; k < 4; k++) x.push(r.x[k][p.i] + p.f * (r.x[k][j] - r.x[k][p.i]));
    return { x: x, u: r.u[p.i], tau2: r.tau2[p.i], i: p.i };
  }

  // ----- 3D view -----
  // World: z up, the motor axis at the origin, the arm (length 1) in the plane z = 0.
  var CAM = { az: -0.75, el: 0.42, dist: 6.0, scale: 150 };
  function project(p, cx, cy) {
    var ca = Math.cos(CAM.az), sa = Math.sin(CAM.az);
    var x = ca * p[0] - sa * p[1];
    var y = sa * p[0] + ca * p[1];
    var ce = Math.cos(CAM.el), se = Math.sin(CAM.el);
    var depth = y * ce - p[2] * se;       // away from the camera
    var up = p[2] * ce + y * se;
    var s = CAM.scale * CAM.dist / (CAM.dist + depth);
    return [cx + s * x, cy - s * up];
  }
  function rigPoints(r, x, offset) {
    var L2 = r.arm > 0 ? r.pendulum / r.arm : 1;
    var c0 = Math.cos(x[0]), s0 = Math.sin(x[0]);
    var a = [offset[0] + c0, offset[1] + s0, 0];
    var tang = [-s0, c0, 0];
    var s1 = Math.sin(x[2]), c1 = Math.cos(x[2]);
    var p = [a[0] + L2 * s1 * tang[0], a[1] + L2 * s1 * tang[1], -L2 * c1];
    return { o: [offset[0], offset[1], 0], a: a, p: p, L2: L2 };
  }
  function line(ctx, pts, color, width, dash) {
    ctx.beginPath();
    ctx.setLineDash(dash || []);
    ctx.strokeStyle = color;
    ctx.lineWidth = width;
    for (var i = 0; i < pts.length; i++) {
      if (i === 0) ctx.moveTo(pts[i][0], pts[i][1]); else ctx.lineTo(pts[i][0], pts[i][1]);
    }
    ctx.stroke();
    ctx.setLineDash([]);
  }
  function drawRig(ctx, r, t, offset, color, cx, cy, label) {
    var P = function (q) { return project(q, cx, cy); };
    var base = -1.35;
    // Ground grid.
    for (var g = -1.5; g <= 1.501; g += 0.5) {
      line(ctx, [P([offset[0] + g, offset[1] - 1.5, base]), P([offset[0] + g, offset[1] + 1.5, base])], COLORS.grid, 1);
      line(ctx, [P([offset[0] - 1.5, offset[1] + g, base]), P([offset[0] + 1.5, offset[1] + g, base])], COLORS.grid, 1);
    }
    // The arm's circle and the motor's post.
    var circ = [];
    for (var k = 0; k <= 64; k++) {
      var a = 2 * Math.PI * k / 64;
      circ.push(P([offset[0] + Math.cos(a), offset[1] + Math.sin(a), 0]));
    }
    line(ctx, circ, "#c9ced8", 1, [4, 4]);
    line(ctx, [P([offset[0], offset[1], base]), P([offset[0], offset[1], 0])], "#7b8494", 7);
    // The reference: the pendulum upright at the arm's reference angle (dashed).
    var s = stateAt(r, t);
    var ref = rigPoints(r, [r.reference[0], 0, r.reference[2], 0], offset);
    line(ctx, [P(ref.o), P(ref.a), P(ref.p)], COLORS.ref, 1.5, [6, 5]);
    // Trail of the tip over the last second.
    var trail = [];
    for (var tt = Math.max(0, t - 1.0); tt <= t + 1e-9; tt += 0.02) {
      trail.push(P(rigPoints(r, stateAt(r, tt).x, offset).p));
    }
    if (trail.length > 1) line(ctx, trail, color + "55", 2);
    var rig = rigPoints(r, s.x, offset);
    var o = P(rig.o), a2 = P(rig.a), p = P(rig.p);
    line(ctx, [o, a2], "#3a4150", 6);
    line(ctx, [a2, p], color, 5);
    ctx.beginPath();
    ctx.fillStyle = color;
    ctx.arc(p[0], p[1], 7, 0, 2 * Math.PI);
    ctx.fill();
    ctx.beginPath();
    ctx.fillStyle = "#3a4150";
    ctx.arc(a2[0], a2[1], 4, 0, 2 * Math.PI);
    ctx.fill();
    // Label under the rig.
    var lp = P([offset[0], offset[1], base - 0.25]);
    ctx.fillStyle = color;
    ctx.font = "13px sans-serif";
    ctx.textAlign = "center";
    ctx.fillText(label, lp[0], lp[1] + 14);
    ctx.textAlign = "left";
    return p;
  }
  function draw3d() {
    var ctx = view.getContext("2d");
    var W = view.width, H = view.height;
    ctx.clearRect(0, 0, W, H);
    ctx.fillStyle = "#fff";
    ctx.fillRect(0, 0, W, H);
    var r = state.run;
    var both = state.compare && state.partner;
    var tip;
    if (both) {
      CAM.scale = 88;
      tip = drawRig(ctx, r, state.t, [0, 0], COLORS.ours, W * 0.26, H * 0.5, r.name);
      drawRig(ctx, state.partner, state.t, [0, 0], COLORS.partner, W * 0.74, H * 0.5, state.partner.name);
    } else {
      CAM.scale = 150;
      tip = drawRig(ctx, r, state.t, [0, 0], COLORS.ours, W / 2, H * 0.46, r.name);
    }
    var s = stateAt(r, state.t);
    ctx.fillStyle = COLORS.text;
    ctx.font = "13px sans-serif";
    ctx.fillText("t = " + state.t.toFixed(2) + " s", 10, 20);
    ctx.fillStyle = COLORS.muted;
    ctx.fillText("theta0 = " + s.x[0].toFixed(3) + "  theta1 = " + s.x[2].toFixed(3) + " rad  u = " + s.u.toFixed(3) + " N m", 10, 38);
    ctx.fillStyle = COLORS.ref;
    ctx.fillText("- - reference (upright)", 10, H - 10);
    return tip;
  }

  // ----- plots -----
  var PANELS = [
    { key: "theta0", label: "theta0 [rad]", get: function (r, i) { return r.x[0][i]; }, ref: function (r) { return r.reference[0]; } },
    { key: "theta0_dot", label: "theta0_dot [rad/s]", get: function (r, i) { return r.x[1][i]; }, ref: function (r) { return r.reference[1]; } },
    { key: "theta1", label: "theta1 [rad]", get: function (r, i) { return r.x[2][i]; }, ref: function (r) { return r.reference[2]; } },
    { key: "theta1_dot", label: "theta1_dot [rad/s]", get: function (r, i) { return r.x[3][i]; }, ref: function (r) { return r.reference[3]; }, bound: function (r) { return r.theta1_dot_max; }, peak: true },
    { key: "u", label: "tau1 [N m]", get: function (r, i) { return r.u[i]; }, step: true, bound: function (r) { return r.u_max; } },
    { key: "tau2", label: "tau2 [N m]", get: function (r, i) { return r.tau2[i]; }, step: true, est: true }
  ];
  function niceTicks(lo, hi, n) {
    var span = hi - lo;
    if (!(span > 0)) return [lo];
    var raw = span / n, mag = Math.pow(10, Math.floor(Math.log(raw) / Math.LN10));
    var norm = raw / mag, step = (norm < 1.5 ? 1 : norm < 3 ? 2 : norm < 7 ? 5 : 10) * mag;
    var out = [];
    for (var v = Math.ceil(lo / step) * step; v <= hi + 1e-9 * span; v += step) out.push(Math.abs(v) < step * 1e-6 ? 0 : v);
    return out;
  }
  function fmt(v, step) {
    var d = Math.max(0, Math.min(4, -Math.floor(Math.log(step) / Math.LN10 + 1e-9)));
    var s = v.toFixed(d);
    return /^-0(\.0*)?$/.test(s) ? s.slice(1) : s;
  }
  function drawPlots() {
    var ctx = plots.getContext("2d");
    var W = plots.width, H = plots.height;
    ctx.fillStyle = "#fff";
    ctx.fillRect(0, 0, W, H);
    var r = state.run, q = state.compare ? state.partner : null;
    var list = q ? [r, q] : [r];
    var t1 = Math.max.apply(null, list.map(duration));
    var tmax = state.window > 0 ? Math.min(state.window, t1) : t1;
    var left = 78, right = 14, top = 24, bottom = 30;
    // Legend.
    ctx.font = "11px sans-serif";
    var lx = left;
    var legend = [[COLORS.ours, [], r.name], [COLORS.ref, [6, 4], "reference"], [COLORS.ref, [2, 3], "bounds"]];
    if (q) legend.splice(1, 0, [COLORS.partner, [], q.name]);
    legend.push([COLORS.ours + "66", [], "plant's peak |theta1_dot| between samples"]);
    legend.forEach(function (l) {
      line(ctx, [[lx, 12], [lx + 22, 12]], l[0], 2, l[1]);
      ctx.fillStyle = COLORS.text;
      ctx.fillText(l[2], lx + 26, 16);
      lx += 36 + ctx.measureText(l[2]).width;
    });
    var ph = (H - top - bottom) / PANELS.length;
    var X = function (t) { return left + (W - left - right) * t / tmax; };
    PANELS.forEach(function (pn, k) {
      var y0 = top + k * ph + 6, y1 = top + (k + 1) * ph - 6;
      var lo = Infinity, hi = -Infinity;
      list.forEach(function (rr) {
        for (var i = 0; i < rr.t.length; i++) {
          if (rr.t[i] > tmax) break;
          var v = pn.get(rr, i);
          if (pn.peak && rr.peak) { lo = Math.min(lo, -rr.peak[i]); hi = Math.max(hi, rr.peak[i]); }
          if (isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
        }
      });
      var extra = [];
      if (pn.ref) extra.push(pn.ref(r));
      if (pn.bound && pn.bound(r) != null) { extra.push(pn.bound(r)); extra.push(-pn.bound(r)); }
      extra.forEach(function (v) { lo = Math.min(lo, v); hi = Math.max(hi, v); });
      if (!isFinite(lo)) { lo = -1; hi = 1; }
      if (hi - lo < 1e-9) { lo -= 0.5; hi += 0.5; }
      var pad = 0.08 * (hi - lo);
      lo -= pad; hi += pad;
      var Y = function (v) { return y1 - (y1 - y0) * (v - lo) / (hi - lo); };
      // Frame, grid, ticks.
      ctx.strokeStyle = COLORS.axis;
      ctx.lineWidth = 1;
      ctx.strokeRect(left, y0, W - left - right, y1 - y0);
      var ticks = niceTicks(lo, hi, 3);
      var step = ticks.length > 1 ? ticks[1] - ticks[0] : 1;
      ctx.font = "11px sans-serif";
      ctx.textAlign = "right";
      ticks.forEach(function (v) {
        line(ctx, [[left, Y(v)], [W - right, Y(v)]], COLORS.grid, 1);
        ctx.fillStyle = COLORS.muted;
        ctx.fillText(fmt(v, step), left - 4, Y(v) + 4);
      });
      ctx.save();
      ctx.translate(14, (y0 + y1) / 2);
      ctx.rotate(-Math.PI / 2);
      ctx.textAlign = "center";
      ctx.fillStyle = COLORS.text;
      ctx.fillText(pn.label, 0, 0);
      ctx.restore();
      ctx.textAlign = "left";
      ctx.save();
      ctx.beginPath();
      ctx.rect(left, y0, W - left - right, y1 - y0);
      ctx.clip();
      // Pulse window.
      if (r.pulse) {
        ctx.fillStyle = "rgba(200,30,30,0.07)";
        ctx.fillRect(X(r.pulse.start), y0, Math.max(2, X(r.pulse.start + r.pulse.duration) - X(r.pulse.start)), y1 - y0);
      }
      if (pn.ref) line(ctx, [[left, Y(pn.ref(r))], [W - right, Y(pn.ref(r))]], COLORS.ref, 1, [6, 4]);
      if (pn.bound && pn.bound(r) != null) {
        var b = pn.bound(r);
        line(ctx, [[left, Y(b)], [W - right, Y(b)]], COLORS.ref, 1.2, [2, 3]);
        line(ctx, [[left, Y(-b)], [W - right, Y(-b)]], COLORS.ref, 1.2, [2, 3]);
      }
      list.forEach(function (rr, m) {
        var color = m === 0 ? COLORS.ours : COLORS.partner;
        if (pn.peak && rr.peak) {
          // The plant's peak |theta1_dot| between samples, as a faint envelope.
          var env = [];
          for (var i = 0; i < rr.t.length && rr.t[i] <= tmax + rr.ts; i++) env.push([X(rr.t[i]), Y(rr.peak[i])]);
          line(ctx, env, color + "44", 1);
          env = [];
          for (i = 0; i < rr.t.length && rr.t[i] <= tmax + rr.ts; i++) env.push([X(rr.t[i]), Y(-rr.peak[i])]);
          line(ctx, env, color + "44", 1);
        }
        var pts = [];
        for (var j = 0; j < rr.t.length && rr.t[j] <= tmax + rr.ts; j++) {
          var v = pn.get(rr, j);
          if (pn.step && pts.length) pts.push([X(rr.t[j]), pts[pts.length - 1][1]]);
          pts.push([X(rr.t[j]), Y(v)]);
        }
        line(ctx, pts, color, 1.6);
        if (pn.est && rr.tau2_hat) {
          var e = [];
          for (j = 0; j < rr.t.length && rr.t[j] <= tmax + rr.ts; j++) e.push([X(rr.t[j]), Y(rr.tau2_hat[j])]);
          line(ctx, e, color, 1, [3, 3]);
        }
      });
      // The time cursor and the current values.
      if (state.t <= tmax) {
        line(ctx, [[X(state.t), y0], [X(state.t), y1]], "#222", 1);
        list.forEach(function (rr, m) {
          var p = locate(rr, state.t);
          var j = Math.min(p.i + 1, rr.t.length - 1);
          var v = pn.step ? pn.get(rr, p.i) : pn.get(rr, p.i) + p.f * (pn.get(rr, j) - pn.get(rr, p.i));
          ctx.beginPath();
          ctx.fillStyle = m === 0 ? COLORS.ours : COLORS.partner;
          ctx.arc(X(state.t), Y(v), 3.5, 0, 2 * Math.PI);
          ctx.fill();
        });
      }
      ctx.restore();
    });
    // Time axis.
    var tt = niceTicks(0, tmax, 8);
    var ts = tt.length > 1 ? tt[1] - tt[0] : 1;
    ctx.fillStyle = COLORS.muted;
    ctx.textAlign = "center";
    tt.forEach(function (v) { ctx.fillText(fmt(v, ts), X(v), H - bottom + 14); });
    ctx.fillText("t [s]", (left + W - right) / 2, H - 3);
    ctx.textAlign = "left";
  }

  // ----- frame -----
  function render() {
    if (!state.run) return;
    var tip = draw3d();
    drawPlots();
    var dur = duration(state.run);
    scrub.max = String(dur);
    scrub.value = String(state.t);
    timeEl.textContent = state.t.toFixed(2) + " / " + dur.toFixed(2) + " s";
    playBtn.textContent = state.playing ? "Pause" : "Play";
    var b = document.body;
    b.setAttribute("data-run", state.run.name);
    b.setAttribute("data-t", state.t.toFixed(3));
    b.setAttribute("data-tip-x", tip[0].toFixed(2));
    b.setAttribute("data-tip-y", tip[1].toFixed(2));
    var rect = view.getBoundingClientRect();
    b.setAttribute("data-view-x", (rect.left + view.clientLeft + window.scrollX).toFixed(1));
    b.setAttribute("data-view-y", (rect.top + view.clientTop + window.scrollY).toFixed(1));
    b.setAttribute("data-ready", "1");
  }
  // The next frame: at the display's next repaint, or after 40 ms if none comes first (a
  // hidden tab or a headless browser running on virtual time paints no frames).
  var frameId = 0;
  function schedule() {
    var id = ++frameId;
    var run = function () { if (id === frameId) { frameId++; tick(performance.now()); } };
    requestAnimationFrame(run);
    setTimeout(run, 40);
  }
  function tick(now) {
    if (!state.playing) { state.last = null; return; }
    if (state.last != null) {
      var dur = Math.max(duration(state.run), state.compare && state.partner ? duration(state.partner) : 0);
      state.t += (now - state.last) / 1000 * state.speed;
      if (state.t >= dur) { state.t = dur; state.playing = false; }
    }
    state.last = now;
    render();
    if (state.playing) schedule();
  }
  function setPlaying(p) {
    state.playing = p;
    state.last = null;
    render();
    if (p) schedule();
  }
  function select(name) {
    var r = byName[name];
    if (!r) return;
    state.run = r;
    state.partner = byName[partnerName(name)] || null;
    sel.value = name;
    cmp.disabled = !state.partner;
    cmpLabel.textContent = state.partner ? "beside: " + state.partner.name : "no partner run";
    desc.textContent = r.description || "";
    state.t = Math.min(state.t, duration(r));
    markTable();
    render();
  }

  // ----- wiring -----
  if (!runs.length) {
    desc.textContent = "No runs in this file.";
    document.body.setAttribute("data-ready", "1");
    return;
  }
  runs.forEach(function (r) {
    var o = document.createElement("option");
    o.value = r.name;
    o.textContent = r.name;
    sel.appendChild(o);
  });
  buildTable();
  sel.addEventListener("change", function () { select(sel.value); });
  cmp.addEventListener("change", function () { state.compare = cmp.checked; markTable(); render(); });
  playBtn.addEventListener("click", function () {
    if (!state.playing && state.t >= duration(state.run) - 1e-9) state.t = 0;
    setPlaying(!state.playing);
  });
  scrub.addEventListener("input", function () { state.t = parseFloat(scrub.value) || 0; render(); });
  speedSel.addEventListener("change", function () { state.speed = parseFloat(speedSel.value) || 1; });
  windowSel.addEventListener("change", function () { state.window = parseFloat(windowSel.value) || 0; render(); });
  document.addEventListener("keydown", function (e) {
    if (e.key === " " && e.target === document.body) { e.preventDefault(); playBtn.click(); }
  });

  var t0 = parseFloat(query.t);
  state.t = isFinite(t0) && t0 > 0 ? t0 : 0;
  var sp = parseFloat(query.speed);
  if (isFinite(sp) && sp > 0) { state.speed = sp; speedSel.value = String(sp); }
  var wn = parseFloat(query.window);
  if (isFinite(wn) && wn >= 0) { state.window = wn; windowSel.value = String(wn); }
  state.compare = query.cmp === "1";
  cmp.checked = state.compare;
  select(byName[query.run] ? query.run : runs[0].name);
  setPlaying(query.paused !== "1");
})();
