// Replay page: one stored trial from GET /api/admin/trials/{id}/timeline, drawn here (no viser, no CDN).
//
// A top-down view of the road follows the HV; play, pause, seek (the slider, or a click on any plot) and
// speed x0.5 to x4. Below, on one time axis: HV and SV speed, p_j, the SV's decision (action and gap as
// colour bands) and the HV's inputs, each with a cursor at the current time. The trial's questionnaire
// score is in the header. Nothing loops: the replay stops at the end; Play starts again from there.
(() => {
  "use strict";

  const $ = (id) => document.getElementById(id);
  const ROLE_COLOURS = { hv: "#2563eb", sv: "#ea580c", lv: "#16a34a", av: "#9ca3af" };
  const PALETTE = ["#2563eb", "#ea580c", "#16a34a", "#7c3aed", "#db2777", "#0891b2", "#ca8a04", "#4b5563"];
  const VIEW_HALF_WIDTH_M = 45; // the top-down view shows the HV +- this far along the road
  const PAD = { left: 44, right: 8, top: 6, bottom: 16 }; // plot margins [px]
  const state = { tl: null, t: 0, playing: false, speed: 1, lastWall: null, frame: 0, draws: 0, seeks: 0 };
  window.tgldReplay = {
    state,
    seek: (t) => seek(t),
    play: () => play(),
    pause: () => pause(),
  };

  function frameAt(t) {
    // The last frame at or before t (binary search over the frame times).
    const ts = state.tl.t_s;
    let lo = 0;
    let hi = ts.length - 1;
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (ts[mid] <= t) lo = mid;
      else hi = mid - 1;
    }
    return lo;
  }

  function lastIndexAt(times, t) {
    let lo = -1;
    let hi = times.length - 1;
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (times[mid] <= t) lo = mid;
      else hi = mid - 1;
    }
    return lo;
  }

  // ---- the top-down view ----------------------------------------------------------------------------

  function laneCentres(tl) {
    // The lanes' centre lines, from where vehicles drove in each lane (the samples hold lane and y).
    const ys = new Map();
    for (const v of tl.vehicles) {
      v.lane.forEach((lane, i) => {
        if (!ys.has(lane)) ys.set(lane, []);
        ys.get(lane).push(v.y_m[i]);
      });
    }
    const out = [];
    for (const [lane, list] of ys) {
      list.sort((a, b) => a - b);
      out.push({ lane, y: list[list.length >> 1] });
    }
    return out.sort((a, b) => a.y - b.y);
  }

  function drawRoad() {
    const tl = state.tl;
    const cv = $("road");
    const g = cv.getContext("2d");
    const i = state.frame;
    const hv = tl.vehicles.find((v) => v.role === "hv") || tl.vehicles[0];
    const cx = hv.x_m[i];
    const scale = cv.width / (2 * VIEW_HALF_WIDTH_M); // px per m
    const lanes = state.lanes;
    const laneW = lanes.length > 1 ? (lanes[lanes.length - 1].y - lanes[0].y) / (lanes.length - 1) : 3.5;
    const yMid = (lanes[0].y + lanes[lanes.length - 1].y) / 2;
    const px = (x) => cv.width / 2 + (x - cx) * scale;
    const py = (y) => cv.height / 2 - (y - yMid) * scale; // +y (left) is up
    g.fillStyle = "#65a30d";
    g.fillRect(0, 0, cv.width, cv.height);
    const top = py(lanes[lanes.length - 1].y + laneW / 2);
    const bottom = py(lanes[0].y - laneW / 2);
    g.fillStyle = "#4b5563";
    g.fillRect(0, top, cv.width, bottom - top);
    g.strokeStyle = "#f9fafb";
    g.lineWidth = 2;
    for (const y of [top, bottom]) {
      g.setLineDash([]);
      g.beginPath();
      g.moveTo(0, y);
      g.lineTo(cv.width, y);
      g.stroke();
    }
    g.setLineDash([12, 12]);
    g.lineDashOffset = (cx * scale) % 24;
    for (let k = 0; k + 1 < lanes.length; k++) {
      const y = py((lanes[k].y + lanes[k + 1].y) / 2);
      g.beginPath();
      g.moveTo(0, y);
      g.lineTo(cv.width, y);
      g.stroke();
    }
    g.setLineDash([]);
    // Distance marks every 10 m, so motion is visible even when nothing else moves.
    g.fillStyle = "#e5e7eb";
    g.font = "10px system-ui, sans-serif";
    for (let x = Math.ceil((cx - VIEW_HALF_WIDTH_M) / 10) * 10; x <= cx + VIEW_HALF_WIDTH_M; x += 10) {
      g.fillRect(px(x), bottom + 2, 1, 6);
      g.fillText(`${x.toFixed(0)} m`, px(x) + 2, bottom + 14);
    }
    for (const v of tl.vehicles) {
      const x = px(v.x_m[i]);
      const y = py(v.y_m[i]);
      g.save();
      g.translate(x, y);
      g.rotate(-v.heading_rad[i]);
      g.fillStyle = ROLE_COLOURS[v.role] || "#9ca3af";
      g.fillRect((-v.length_m / 2) * scale, (-v.width_m / 2) * scale, v.length_m * scale, v.width_m * scale);
      if (v.blinker[i] !== 0) {
        // The blinker's side (+1 left, -1 right) lit at the front corner.
        g.fillStyle = "#facc15";
        const side = v.blinker[i] > 0 ? -1 : 1;
        g.fillRect((v.length_m / 2) * scale - 4, side * (v.width_m / 2) * scale - 3, 5, 5);
      }
      g.restore();
      g.fillStyle = "#f9fafb";
      g.fillText(`${v.role.toUpperCase()} ${v.speed_mps[i].toFixed(1)} m/s`, x - 20, y - (v.width_m / 2) * scale - 4);
    }
  }

  // ---- plots ------------------------------------------------------------------------------------------

  function axes(cv, yMin, yMax) {
    const w = cv.width - PAD.left - PAD.right;
    const h = cv.height - PAD.top - PAD.bottom;
    const d = state.tl.duration_s || 1;
    return {
      x: (t) => PAD.left + (t / d) * w,
      y: (v) => PAD.top + h - ((v - yMin) / (yMax - yMin || 1)) * h,
      tOf: (px) => ((px - PAD.left) / w) * d,
      w,
      h,
    };
  }

  function frame(g, cv, ax, yMin, yMax, ticks) {
    g.fillStyle = "#fff";
    g.fillRect(0, 0, cv.width, cv.height);
    g.strokeStyle = "#e5e7eb";
    g.fillStyle = "#6b7280";
    g.font = "10px system-ui, sans-serif";
    g.lineWidth = 1;
    for (const v of ticks) {
      g.beginPath();
      g.moveTo(PAD.left, ax.y(v));
      g.lineTo(PAD.left + ax.w, ax.y(v));
      g.stroke();
      g.fillText(String(v), 4, ax.y(v) + 3);
    }
    const d = state.tl.duration_s;
    const step = d > 40 ? 10 : d > 15 ? 5 : d > 4 ? 1 : 0.5;
    for (let t = 0; t <= d + 1e-9; t += step) g.fillText(`${t.toFixed(step < 1 ? 1 : 0)} s`, ax.x(t) - 6, cv.height - 3);
    // Events (start, blinker_on, merge_done, ...) as faint vertical marks.
    g.strokeStyle = "#d1d5db";
    for (const e of state.tl.events) {
      g.beginPath();
      g.moveTo(ax.x(e.t_s), PAD.top);
      g.lineTo(ax.x(e.t_s), PAD.top + ax.h);
      g.stroke();
    }
  }

  function line(g, ax, ts, vs, colour, stepwise) {
    if (!ts.length) return;
    g.strokeStyle = colour;
    g.lineWidth = 1.5;
    g.beginPath();
    ts.forEach((t, k) => {
      if (k === 0) g.moveTo(ax.x(t), ax.y(vs[k]));
      else {
        if (stepwise) g.lineTo(ax.x(t), ax.y(vs[k - 1]));
        g.lineTo(ax.x(t), ax.y(vs[k]));
      }
    });
    if (stepwise) g.lineTo(ax.x(state.tl.duration_s), ax.y(vs[vs.length - 1]));
    g.stroke();
  }

  function colourOf(map, value) {
    if (!map.has(value)) map.set(value, PALETTE[map.size % PALETTE.length]);
    return map.get(value);
  }

  function bands(g, ax, ts, values, y0, h, colours) {
    ts.forEach((t, k) => {
      const t1 = k + 1 < ts.length ? ts[k + 1] : state.tl.duration_s;
      g.fillStyle = colourOf(colours, values[k]);
      const x0 = Math.floor(ax.x(t));
      g.fillRect(x0, y0, Math.max(1, Math.ceil(ax.x(t1)) - x0), h); // whole pixels: no seams between bands
    });
  }

  function renderPlots() {
    // Each plot's static picture is drawn once into an off-screen canvas; a frame copies it and adds the cursor.
    const tl = state.tl;
    const hv = tl.vehicles.find((v) => v.role === "hv");
    const sv = tl.vehicles.find((v) => v.role === "sv");
    const plots = [];
    const make = (id, yMin, yMax, ticks, draw) => {
      const cv = $(id);
      const off = document.createElement("canvas");
      off.width = cv.width;
      off.height = cv.height;
      const g = off.getContext("2d");
      const ax = axes(cv, yMin, yMax);
      frame(g, cv, ax, yMin, yMax, ticks);
      draw(g, ax);
      plots.push({ cv, off, ax });
      cv.addEventListener("click", (ev) => {
        const r = cv.getBoundingClientRect();
        seek(ax.tOf(((ev.clientX - r.left) / r.width) * cv.width));
      });
    };
    const speeds = tl.vehicles.flatMap((v) => (v.role === "hv" || v.role === "sv" ? v.speed_mps : []));
    const vMax = Math.max(5, Math.ceil(Math.max(...speeds) / 5) * 5);
    make("plot-speed", 0, vMax, [0, vMax / 2, vMax], (g, ax) => {
      if (hv) line(g, ax, tl.t_s, hv.speed_mps, ROLE_COLOURS.hv, false);
      if (sv) line(g, ax, tl.t_s, sv.speed_mps, ROLE_COLOURS.sv, false);
    });
    make("plot-pj", 0, 1, [0, 0.5, 1], (g, ax) => line(g, ax, tl.decisions.t_s, tl.decisions.p_j, "#111827", true));
    const actionColours = new Map();
    const gapColours = new Map();
    make("plot-decision", 0, 1, [], (g, ax) => {
      bands(g, ax, tl.decisions.t_s, tl.decisions.action, PAD.top, ax.h / 2 - 2, actionColours);
      bands(g, ax, tl.decisions.t_s, tl.decisions.gap, PAD.top + ax.h / 2 + 2, ax.h / 2 - 2, gapColours);
      if (!tl.decisions.t_s.length) g.fillText("no SV decisions stored", PAD.left + 4, PAD.top + 12);
    });
    const legend = $("decision-legend");
    legend.replaceChildren();
    for (const [title, map] of [["action", actionColours], ["gap", gapColours]]) {
      legend.append(`${title}:`);
      for (const [value, colour] of map) {
        const sw = document.createElement("i");
        sw.style.background = colour;
        legend.append(sw, value);
      }
      legend.append(" ");
    }
    make("plot-inputs", -1, 1, [-1, 0, 1], (g, ax) => {
      line(g, ax, tl.inputs.t_s, tl.inputs.throttle, "#16a34a", true);
      line(g, ax, tl.inputs.t_s, tl.inputs.brake, "#dc2626", true);
      line(g, ax, tl.inputs.t_s, tl.inputs.steer, "#7c3aed", true);
      if (!tl.inputs.t_s.length) g.fillText("no inputs applied", PAD.left + 4, PAD.top + 12);
    });
    state.plots = plots;
  }

  function drawCursors() {
    for (const p of state.plots) {
      const g = p.cv.getContext("2d");
      g.drawImage(p.off, 0, 0);
      const x = p.ax.x(state.t);
      g.strokeStyle = "#b91c1c";
      g.lineWidth = 1.5;
      g.beginPath();
      g.moveTo(x, PAD.top);
      g.lineTo(x, PAD.top + p.ax.h);
      g.stroke();
    }
  }

  function readout() {
    const tl = state.tl;
    const d = lastIndexAt(tl.decisions.t_s, state.t);
    const k = lastIndexAt(tl.inputs.t_s, state.t);
    const hv = tl.vehicles.find((v) => v.role === "hv");
    const parts = [];
    if (hv) parts.push(`HV ${hv.speed_mps[state.frame].toFixed(1)} m/s`);
    if (d >= 0) parts.push(`p_j ${tl.decisions.p_j[d].toFixed(2)}`, `action ${tl.decisions.action[d]}`, `gap ${tl.decisions.gap[d]}`);
    if (k >= 0) parts.push(`throttle ${tl.inputs.throttle[k].toFixed(2)}`, `brake ${tl.inputs.brake[k].toFixed(2)}`);
    $("readout").textContent = parts.join(" · ");
  }

  function draw() {
    state.frame = frameAt(state.t);
    drawRoad();
    drawCursors();
    readout();
    $("seek").value = String(state.t);
    $("time").textContent = `${state.t.toFixed(1)} s / ${state.tl.duration_s.toFixed(1)} s`;
    state.draws += 1;
  }

  // ---- playback ---------------------------------------------------------------------------------------

  function seek(t) {
    state.t = Math.min(Math.max(0, Number(t) || 0), state.tl.duration_s);
    state.seeks += 1;
    draw();
  }

  function tick(wall) {
    if (!state.playing) return;
    if (state.lastWall !== null) state.t += ((wall - state.lastWall) / 1000) * state.speed;
    state.lastWall = wall;
    if (state.t >= state.tl.duration_s) {
      state.t = state.tl.duration_s;
      pause();
    }
    draw();
    if (state.playing) requestAnimationFrame(tick);
  }

  function play() {
    if (state.playing) return;
    if (state.t >= state.tl.duration_s) state.t = 0;
    state.playing = true;
    state.lastWall = null;
    $("play").textContent = "❚❚ Pause";
    $("play").setAttribute("aria-label", "pause");
    requestAnimationFrame(tick);
  }

  function pause() {
    state.playing = false;
    $("play").textContent = "▶ Play";
    $("play").setAttribute("aria-label", "play");
  }

  async function load() {
    const trial = new URLSearchParams(location.search).get("trial");
    const err = $("load-error");
    if (!trial) {
      err.textContent = "no trial given: open the replay from a trial's row on the admin page (?trial=ID)";
      err.hidden = false;
      return;
    }
    const r = await fetch(`/api/admin/trials/${encodeURIComponent(trial)}/timeline`, { cache: "no-store" });
    const body = await r.json().catch(() => ({}));
    if (!r.ok) {
      err.textContent = `cannot replay this trial: ${typeof body.detail === "string" ? body.detail : `HTTP ${r.status}`}`;
      err.hidden = false;
      return;
    }
    state.tl = body;
    state.lanes = laneCentres(body);
    $("trial-label").textContent = body.trial.label;
    const s = body.trial.trust_score_normalised;
    $("score").textContent = s == null ? "no trust score yet" : `trust score ${s.toFixed(2)} (${body.trial.trust_group})`;
    $("seek").max = String(body.duration_s);
    $("seek").addEventListener("input", (ev) => seek(ev.target.value));
    $("play").addEventListener("click", () => (state.playing ? pause() : play()));
    $("speed").addEventListener("change", (ev) => {
      state.speed = Number(ev.target.value);
    });
    renderPlots();
    draw();
    document.body.dataset.loaded = "true";
  }

  load().catch((e) => {
    $("load-error").textContent = `the replay failed: ${e.message}`;
    $("load-error").hidden = false;
  });
})();
