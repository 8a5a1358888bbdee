// rwdither view: strip charts of the streams the server names (schema messages), driven by the
// channel list, not by a fixed set. Read-only: the page only listens on its WebSocket; a recorded
// log's seek, pause and speed open a new connection (/ws?from=S&speed=X) for this page alone.
"use strict";
(function () {
  const WINDOW_S = 60;           // seconds of each stream kept and drawn
  const REDRAW_MS = 200;
  const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
                  "#7f7f7f", "#bcbd22"];
  // charts: each channel goes to the first group whose test its name passes (the wheel index
  // suffix _0, _1, ... taken off); channels no group takes are in the "all channels" table only
  const GROUPS = [
    {id: "rate", title: "wheel rate", unit: "rad/s",
     test: b => ["rate_rad_s", "rate_meas_rad_s", "rate_est_rad_s"].includes(b)},
    {id: "tach", title: "tach counts", unit: "counts", test: b => b === "tach_counts", stepped: true},
    {id: "request", title: "torque request: offset, dither, feed-forward", unit: "N-m",
     test: b => ["request_nm", "offset_nm", "dither_fsw_nm", "viscous_nm", "coulomb_nm", "dither_amp_nm"].includes(b),
     stepped: true},
    {id: "torque", title: "command sent, measured reaction, drive's torque", unit: "N-m",
     test: b => ["cmd_torque_nm", "motor_torque_nm", "torque_sensor_nm", "reaction_torque_nm", "drive_torque_nm"].includes(b),
     steppedIf: b => b === "cmd_torque_nm" || b === "motor_torque_nm"},
    {id: "att", title: "attitude error", unit: "rad", test: b => /^att_err_[xyz]_rad$/.test(b)},
    {id: "mode", title: "mode, window, enable, faults", unit: "-",
     test: b => ["mode", "in_window", "enable", "dither_enabled", "fault", "drive_fault", "tach_verdict",
                 "comp_sign"].includes(b), stepped: true},
    {id: "timing", title: "loop: lag past the deadline", unit: "s", test: b => b === "lag_s"},
    // any other channel named, or documented in the channel dictionary, as an estimate (the friction
    // estimates of an adaptive compensation): one chart per unit
    {id: "estimate", title: "friction estimates", byUnit: true, test: (b, c, doc) => /estimat/.test(c + " " + doc)},
  ];
  const $ = id => document.getElementById(id);
  const base = c => c.replace(/_\d+$/, "");
  const wheelOf = c => { const m = /_(\d+)$/.exec(c); return m ? m[1] : null; };
  const axisFmt = (u, splits) => splits.map(v => v === null || v === undefined ? "" :
    (v !== 0 && Math.abs(v) < 1e-3) || Math.abs(v) >= 1e6 ? v.toExponential(1) : String(Number(v.toPrecision(4))));
  let wheel = new URLSearchParams(location.search).get("wheel") || "";
  const fmt = v => v === null || v === undefined ? "-" :
    (Number.isInteger(v) ? String(v) : Math.abs(v) >= 1e5 || (Math.abs(v) < 1e-3 && v !== 0) ?
      v.toExponential(4) : String(Number(v.toPrecision(6))));

  let ws = null, hello = null, streams = {}, charts = [], events = [], markers = [], dirty = false;
  let pending = null, viewerText = "", playing = true, pos = 0, speed = 1, dragging = false, lastT = null;

  function reset() {
    streams = {}; events = []; markers = []; lastT = null;
    $("events").textContent = "";
    rebuild();
  }

  function stream(name) {
    return streams[name] || (streams[name] = {columns: [], units: [], data: [], tIdx: -1, last: null});
  }

  function onSchema(m) {
    const s = stream(m.stream);
    s.columns = m.columns; s.units = m.units; s.docs = m.docs || []; s.tIdx = m.columns.indexOf("t_s");
    const sel = $("wheel"), have = new Set([...sel.options].map(o => o.value));
    for (const c of m.columns) {
      const w = m.stream === "cycle" ? wheelOf(c) : null;
      if (w !== null && !have.has(w)) { sel.add(new Option(w, w)); have.add(w); }
    }
    sel.value = wheel;
    s.data = m.columns.map(() => []); s.last = null;
    rebuild();
  }

  function addRows(name, rows) {
    const s = streams[name];
    if (!s || s.tIdx < 0 || !rows.length) return;
    const ti = s.tIdx;
    for (const r of rows) {
      const t = r[ti];
      const xs = s.data[ti];
      if (xs.length && t < xs[xs.length - 1]) s.data = s.data.map(() => []);   // time went back: another run
      const dd = s.data;
      if (name === "hr") {
        const fi = s.columns.indexOf("fault");
        if (fi >= 0 && r[fi] && s.last && !s.last[fi]) markers.push({t, label: "backend fault", sev: 3});
      }
      for (let j = 0; j < r.length; j++) dd[j].push(r[j]);
      s.last = r;
      if (pending !== null) { markers.push({t, label: "phase " + pending, sev: 1}); pending = null; }
      lastT = t;
    }
  }

  function trim() {
    for (const s of Object.values(streams)) {
      const xs = s.data[s.tIdx];
      if (!xs || !xs.length) continue;
      const lo = xs[xs.length - 1] - WINDOW_S;
      let i = 0;
      while (i < xs.length && xs[i] < lo) i++;
      if (i > 0) s.data = s.data.map(a => a.slice(i));
    }
    if (lastT !== null) markers = markers.filter(m => m.t >= lastT - WINDOW_S);
  }

  function addEvents(evs) {
    const list = $("events");
    for (const e of evs) {      // [cycle, t_s, id, name, severity, text]
      events.push(e);
      markers.push({t: e[1], label: e[3], sev: e[4]});
      const li = document.createElement("li");
      li.className = "s" + e[4];
      li.textContent = `t ${fmt(e[1])} s  ${e[3]}: ${e[5]}`;
      list.insertBefore(li, list.firstChild);
    }
    while (list.childNodes.length > 200) list.removeChild(list.lastChild);
  }

  function drawMarkers(u) {
    const ctx = u.ctx, [x0, x1] = [u.scales.x.min, u.scales.x.max];
    ctx.save();
    ctx.lineWidth = 1;
    for (const m of markers) {
      if (m.t < x0 || m.t > x1) continue;
      const x = Math.round(u.valToPos(m.t, "x", true)) + 0.5;
      ctx.strokeStyle = m.sev >= 3 ? "#d62728" : m.sev === 2 ? "#ff9f1c" : "#8a94a0";
      ctx.setLineDash(m.sev >= 2 ? [] : [3, 3]);
      ctx.beginPath(); ctx.moveTo(x, u.bbox.top); ctx.lineTo(x, u.bbox.top + u.bbox.height); ctx.stroke();
    }
    ctx.restore();
  }

  function xRange() {
    if (lastT === null) return [0, 1];
    let lo = lastT;
    for (const s of Object.values(streams)) {
      const xs = s.data[s.tIdx];
      if (xs && xs.length) lo = Math.min(lo, xs[0]);
    }
    lo = Math.max(lo, lastT - WINDOW_S);
    return lo < lastT ? [lo, lastT] : [lastT - 1, lastT];
  }

  function yRange(u, min, max) {
    if (min === null || max === null) return [-1, 1];
    if (min === max) { const pad = Math.abs(min) * 0.1 || 1; return [min - pad, max + pad]; }
    return uPlot.rangeNum(min, max, 0.1, true);
  }

  function enumText(name, v) {
    const e = hello && hello.enums && hello.enums[base(name)];
    return e && e[String(v)] ? ` ${e[String(v)]}` : "";
  }

  function rebuild() {
    for (const c of charts) c.u.destroy();
    charts = [];
    const host = $("charts");
    host.textContent = "";
    const taken = new Set();
    const parts = [];
    for (const g of GROUPS) {
      const series = [];
      for (const [sname, s] of Object.entries(streams)) {
        s.columns.forEach((c, j) => {
          if (c === "t_s" || taken.has(sname + ":" + c) || !g.test(base(c), c, s.docs[j] || "")) return;
          taken.add(sname + ":" + c);
          const w = sname === "cycle" ? wheelOf(c) : null;
          if (wheel && w !== null && w !== wheel) return;
          series.push({stream: sname, col: j, name: c, unit: s.units[j]});
        });
      }
      if (!g.byUnit) { parts.push([g, series]); continue; }
      const units = [...new Set(series.map(x => x.unit))];
      for (const un of units) parts.push([{...g, unit: un}, series.filter(x => x.unit === un)]);
    }
    for (const [g, series] of parts) {
      if (!series.length) continue;
      const names = series.map(x => x.name);
      for (const x of series)
        x.label = names.filter(n => n === x.name).length > 1 ? `${x.name} (${x.stream})` : x.name;
      const el = document.createElement("div");
      el.className = "chart"; el.dataset.group = g.id;
      const h = document.createElement("h3");
      h.textContent = g.title + " ";
      const un = document.createElement("span");
      un.className = "unit"; un.textContent = `[${g.unit || series[0].unit}]`;
      h.appendChild(un);
      el.appendChild(h);
      const plot = document.createElement("div");
      el.appendChild(plot);
      const vals = document.createElement("div");
      vals.className = "values";
      series.forEach((x, i) => {
        const item = document.createElement("span");
        item.className = "value"; item.dataset.channel = x.name;
        for (const [cls, text] of [["sw", ""], ["n", x.label], ["v", "-"]]) {
          const sp = document.createElement("span");
          sp.className = cls; sp.textContent = text;
          item.appendChild(sp);
          if (cls === "n") item.appendChild(document.createTextNode(" "));
        }
        item.querySelector(".sw").style.background = COLORS[i % COLORS.length];
        vals.appendChild(item);
        x.valueEl = item.querySelector(".v");
      });
      el.appendChild(vals);
      host.appendChild(el);
      const stepped = x => g.stepped || (g.steppedIf && g.steppedIf(base(x.name)));
      const opts = {
        width: Math.max(300, plot.clientWidth || 540), height: 170,
        legend: {show: false}, cursor: {sync: {key: "rwdither"}, drag: {x: false, y: false}},
        scales: {x: {time: false, range: () => xRange()}, y: {range: yRange}},
        axes: [{size: 28, values: axisFmt}, {size: 62, values: axisFmt}],
        series: [{label: "t_s"}, ...series.map((x, i) => ({
          label: x.label, stroke: COLORS[i % COLORS.length], width: 1.25, spanGaps: true,
          points: {show: false}, paths: stepped(x) ? uPlot.paths.stepped({align: 1}) : undefined}))],
        hooks: {draw: [drawMarkers]},
      };
      const u = new uPlot(opts, [[], ...series.map(() => [])], plot);
      charts.push({g, series, u, plot});
    }
    dirty = true;
  }

  function chartData(c) {
    const by = {};
    c.series.forEach((x, i) => (by[x.stream] = by[x.stream] || []).push([x, i]));
    const names = Object.keys(by);
    const tables = names.map(n => {
      const s = streams[n];
      return [s.data[s.tIdx] || [], ...by[n].map(([x]) => s.data[x.col] || [])];
    });
    let data = tables.length === 1 ? tables[0] : uPlot.join(tables);
    // join orders series by table; put them back in the chart's order
    const order = [];
    names.forEach(n => by[n].forEach(([, i]) => order.push(i)));
    const out = [data[0]];
    c.series.forEach((_, i) => out.push(data[1 + order.indexOf(i)]));
    return out;
  }

  function redraw() {
    if (!dirty) return;
    dirty = false;
    trim();
    for (const c of charts) {
      c.u.setData(chartData(c));
      for (const x of c.series) {
        const s = streams[x.stream];
        x.valueEl.textContent = s && s.last ?
          `${fmt(s.last[x.col])}${enumText(x.name, s.last[x.col])} ${x.unit === "-" ? "" : x.unit}` : "-";
      }
    }
    $("now").textContent = lastT === null ? "-" : fmt(lastT);
    const tb = $("channels").tBodies[0];
    const rows = [];
    for (const [sname, s] of Object.entries(streams))
      s.columns.forEach((c, j) => rows.push([sname, c, s.last ? s.last[j] : null, s.units[j], (s.docs || [])[j]]));
    while (tb.rows.length > rows.length) tb.deleteRow(-1);
    rows.forEach(([sname, c, v, unit, doc], k) => {
      let tr = tb.rows[k];
      if (!tr) { tr = tb.insertRow(); tr.insertCell(); tr.insertCell().className = "val"; tr.insertCell(); }
      const label = Object.keys(streams).length > 1 ? `${c} (${sname})` : c;
      if (tr.cells[0].textContent !== label) { tr.cells[0].textContent = label; tr.dataset.channel = c; tr.title = doc || ""; }
      tr.cells[1].textContent = fmt(v) + enumText(c, v);
      tr.cells[2].textContent = unit;
    });
    $("viewers").textContent = viewerText;
    if (hello && hello.mode === "log" && !dragging) {
      $("seek").value = pos;
      $("pos").textContent = `${pos.toFixed(1)} / ${hello.log.duration.toFixed(1)} s`;
    }
  }

  function onStats(m) {
    const v = m.viewers.map(x => `#${x.id}${x.id === m.you ? " (this page)" : ""}: ${x.dropped} dropped`);
    viewerText = `viewers ${m.viewers.length}: ${v.join(", ")}` +
      (m.feed_overflow ? `; server behind: ${m.feed_overflow} frames lost` : "");
    dirty = true;
  }

  function onHello(m) {
    hello = m;
    reset();
    $("mode").textContent = m.mode === "log" ? "log player" : "live";
    $("title").textContent = m.title || "";
    if (m.mode === "log") {
      $("player").hidden = false;
      const sk = $("seek");
      sk.max = m.log.duration; pos = m.log.pos; speed = m.log.speed;
      const sel = $("speed");
      if (!sel.options.length) for (const x of m.log.speeds) sel.add(new Option(x + "x", x));
      sel.value = String(speed);
      $("phases").textContent = m.log.phases.map(p => `${p.name} @${p.start.toFixed(0)} s`).join(" | ");
    }
  }

  function onMessage(ev) {
    const m = JSON.parse(ev.data);
    switch (m.type) {
      case "hello": onHello(m); break;
      case "schema": onSchema(m); break;
      case "phase": $("phase").textContent = m.phase || "-"; pending = m.phase; break;
      case "data":
        for (const [n, rows] of Object.entries(m.rows || {})) addRows(n, rows);
        if (m.events && m.events.length) addEvents(m.events);
        if (m.pos !== undefined) pos = m.pos;
        dirty = true; break;
      case "position": pos = m.pos; dirty = true; break;
      case "stats": onStats(m); break;
      case "end": pos = m.pos; setPlaying(false, true); dirty = true; break;
    }
  }

  function connect() {
    if (ws) { ws.onclose = null; ws.close(); }
    let q = "";
    if (hello && hello.mode === "log") q = `?from=${pos}&speed=${speed}`;
    const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws" + q;
    ws = new WebSocket(url);
    ws.onopen = () => { $("conn").textContent = "connected"; $("conn").className = "item ok"; };
    ws.onmessage = onMessage;
    ws.onclose = () => {
      $("conn").textContent = "disconnected"; $("conn").className = "item bad";
      if (!hello || hello.mode !== "log") setTimeout(connect, 2000);    // live: the run may come back
    };
  }

  function setPlaying(on, ended) {
    playing = on;
    $("play").textContent = on ? "pause" : (ended ? "replay" : "play");
    if (!on && ws && !ended) { ws.onclose = null; ws.close(); ws = null; $("conn").textContent = "paused"; }
  }

  $("play").addEventListener("click", () => {
    if (playing) { setPlaying(false, false); return; }
    if (hello && pos >= hello.log.duration) pos = 0;
    setPlaying(true); connect();
  });
  $("seek").addEventListener("input", () => { dragging = true; $("pos").textContent = `${(+$("seek").value).toFixed(1)} s`; });
  $("seek").addEventListener("change", () => {
    dragging = false; pos = +$("seek").value;
    if (playing) connect(); else dirty = true;
  });
  $("wheel").addEventListener("change", () => { wheel = $("wheel").value; rebuild(); });
  $("speed").addEventListener("change", () => { speed = +$("speed").value; if (playing) connect(); });
  window.addEventListener("resize", () => {
    for (const c of charts) c.u.setSize({width: Math.max(300, c.plot.clientWidth), height: 170});
  });
  setInterval(redraw, REDRAW_MS);
  connect();
})();
