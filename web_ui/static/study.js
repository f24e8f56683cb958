// Study page: participants in bulk and their links, the live monitor of every session, steering
// (each action is written to the audit log by the server), the tally per condition order.
// The browser sends the admin's login with every same-origin request, as on /admin.
(() => {
  "use strict";

  const MONITOR_MS = 1000; // the monitor is polled this often
  const STUDY_MS = 5000; // the tallies, /healthz and the audit log this often
  const $ = (id) => document.getElementById(id);
  const studyId = Number.parseInt(location.pathname.replace(/\/+$/, "").split("/").pop() || "", 10);
  const api = `/api/admin/studies/${studyId}`;
  const debug = { refreshes: 0, lastError: null, lastBulk: null, monitor: null };
  window.tgldStudy = debug;
  let healthAlerts = [];

  const { call, cell } = window.tgldPage; // auth.js

  function anchor(href, text, cls) {
    const a = document.createElement("a");
    a.href = href;
    a.target = "_blank";
    a.rel = "noopener";
    a.textContent = text;
    if (cls) a.className = cls;
    return a;
  }

  function fmtS(s) {
    if (s == null) return "";
    if (s < 60) return `${s.toFixed(0)} s`;
    const m = Math.floor(s / 60);
    return m < 60 ? `${m} min ${Math.floor(s % 60)} s` : `${Math.floor(m / 60)} h ${m % 60} min`;
  }

  function fmtTime(iso) {
    if (!iso) return "";
    const d = new Date(iso.endsWith("Z") || iso.includes("+") ? iso : iso + "Z");
    return d.toLocaleString();
  }

  // ---- the study ------------------------------------------------------------------

  async function loadStudy() {
    const s = await call(api);
    document.title = `TGLD Lab · ${s.name}`;
    $("study-name").textContent = s.name + (s.is_demo ? " (demo)" : "");
    $("study-description").textContent = s.description;
    const target = s.target_n == null ? "no target N" : `target N ${s.target_n}`;
    $("study-facts").textContent = `protocol ${s.protocol_id ?? "?"} v${s.protocol_version ?? "?"} · `
      + `counterbalancing ${s.counterbalancing ?? "?"} of ${s.conditions.join(", ")} · ${s.sessions} sessions · `
      + `${s.completed} completed · ${target}`;
    const body = document.querySelector("#tallies tbody");
    body.replaceChildren();
    for (const t of s.tallies) {
      const tr = document.createElement("tr");
      cell(tr, t.condition_order.join(" → "));
      cell(tr, String(t.sessions));
      cell(tr, String(t.completed));
      body.appendChild(tr);
    }
  }

  async function loadHealth() {
    // /healthz may list every writer's health (``writers``); older servers do not: then only its status.
    const pill = $("health");
    try {
      const r = await fetch("/healthz", { cache: "no-store" });
      const h = await r.json();
      pill.textContent = `${h.status} · ${h.active_sessions ?? "?"} active`;
      pill.className = "pill " + (h.status === "ok" ? "pill-ok" : "pill-bad");
      const alerts = [];
      if (h.status !== "ok") alerts.push(`server status: ${String(h.status).replace(/_/g, " ")}`);
      for (const [i, w] of (Array.isArray(h.writers) ? h.writers : []).entries()) {
        if (w.alive === false) alerts.push(`database writer ${i} has stopped`);
        else if (w.consecutive_failures > 0) {
          alerts.push(`database writes failing (${w.consecutive_failures} in a row): ${w.last_error ?? ""}`);
        }
        const rows = w.quarantined_rows ?? 0;
        if (rows > 0) alerts.push(`${rows} rows could not be stored and are kept in writer_quarantine`);
      }
      healthAlerts = alerts;
    } catch (err) {
      pill.textContent = "unreachable";
      pill.className = "pill pill-bad";
      healthAlerts = ["the server does not answer /healthz"];
    }
  }

  async function loadAudit() {
    const entries = await call(`${api}/audit?limit=50`);
    const body = document.querySelector("#audit tbody");
    body.replaceChildren();
    for (const e of entries) {
      const tr = document.createElement("tr");
      cell(tr, fmtTime(e.at));
      cell(tr, e.actor);
      cell(tr, e.action.replace(/_/g, " "));
      cell(tr, e.participant_code ?? "");
      cell(tr, e.detail);
      body.appendChild(tr);
    }
  }

  // ---- bulk creation ----------------------------------------------------------------

  function linkUrls(ids) {
    const q = ids ? `?ids=${ids.join(",")}` : "";
    return { csv: `${api}/links.csv${q}`, sheet: `${api}/links.html${q}` };
  }

  $("bulk-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const err = $("bulk-error");
    err.hidden = true;
    $("bulk-done").hidden = true; // a failed create must not leave the previous links on show
    const mode = document.querySelector('input[name="mode"]:checked').value;
    const body = { is_test: $("bulk-test").checked };
    if (mode === "pattern") {
      body.pattern = $("bulk-pattern").value.trim();
      body.count = Number.parseInt($("bulk-count").value, 10);
      body.start = Number.parseInt($("bulk-start").value || "1", 10);
    } else {
      body.codes = $("bulk-codes").value;
    }
    $("bulk-btn").disabled = true;
    try {
      const made = await call(`${api}/participants`, {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify(body),
      });
      debug.lastBulk = made;
      const ids = made.sessions.map((s) => s.session_id);
      const urls = linkUrls(ids);
      $("bulk-csv").href = urls.csv;
      $("bulk-sheet").href = urls.sheet;
      $("bulk-summary").textContent = `Created ${ids.length} session${ids.length === 1 ? "" : "s"}: `
        + made.sessions.map((s) => s.participant_code).join(", ") + ". Their ";
      $("bulk-done").hidden = false;
      await Promise.all([refreshMonitor(), loadStudy(), loadAudit()]);
    } catch (e) {
      err.textContent = `Could not create the sessions: ${e.message}`;
      err.hidden = false;
    } finally {
      $("bulk-btn").disabled = false;
    }
  });

  // ---- steering -----------------------------------------------------------------------

  const ACTIONS = [
    // [action, label, phases it applies in]
    ["interrupt", "interrupt", new Set(["driving", "paused"])],
    ["repeat", "repeat", new Set(["held"])],
    ["skip", "skip", new Set(["held"])],
    ["close", "close", null], // every phase but closed
  ];

  async function steer(s, action, button) {
    const err = $("steer-error");
    err.hidden = true;
    if (action === "close" && !window.confirm(`Close the session of ${s.participant_code}? It cannot be resumed.`)) {
      return;
    }
    button.disabled = true;
    try {
      await call(`/api/admin/sessions/${s.session_id}/steer`, {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ action }),
      });
    } catch (e) {
      err.textContent = `Could not ${action} ${s.participant_code}'s session: ${e.message}`;
      err.hidden = false;
    }
    await Promise.all([refreshMonitor(), loadAudit()]);
  }

  async function reissue(s) {
    const err = $("steer-error");
    err.hidden = true;
    if (!window.confirm(`Give ${s.participant_code} a new link? The old link stops working at once.`)) return;
    try {
      const made = await call(`/api/admin/sessions/${s.session_id}/reissue`, { method: "POST" });
      debug.lastReissue = made;
    } catch (e) {
      err.textContent = `Could not reissue the link: ${e.message}`;
      err.hidden = false;
    }
    await Promise.all([refreshMonitor(), loadAudit()]);
  }

  async function remove(s) {
    const err = $("steer-error");
    err.hidden = true;
    const typed = window.prompt(
      `Delete the test session of ${s.participant_code} with all its data? Type its code to confirm.`);
    if (typed === null) return;
    try {
      await call(`/api/admin/sessions/${s.session_id}?confirm=${encodeURIComponent(typed.trim())}`,
        { method: "DELETE" });
    } catch (e) {
      err.textContent = `Could not delete the session: ${e.message}`;
      err.hidden = false;
    }
    await Promise.all([refreshMonitor(), loadStudy(), loadAudit()]);
  }

  function button(text, onClick, enabled) {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = text;
    b.disabled = !enabled;
    b.dataset.action = text;
    b.addEventListener("click", () => onClick(b));
    return b;
  }

  // ---- the monitor ---------------------------------------------------------------------

  // Rows are kept and updated in place (not rebuilt every second), so a researcher's click on a
  // steering button never lands on a row that is being replaced.
  const rows = new Map(); // session id -> { tr, cells, buttons, links, s }

  function makeRow(s) {
    const tr = document.createElement("tr");
    tr.dataset.sessionId = String(s.session_id);
    tr.dataset.code = s.participant_code;
    const names = ["who", "phase", "step", "onStep", "connections", "lastInput", "speed", "pj", "missed", "order",
      "alerts", "steer", "links"];
    const cells = {};
    for (const n of names) cells[n] = cell(tr, "", n === "onStep" ? "on-step" : n === "lastInput" ? "last-input" : n);
    const entry = { tr, cells, buttons: {}, s };
    cells.who.textContent = s.participant_code;
    if (s.is_test) {
      const b = document.createElement("span");
      b.className = "badge";
      b.textContent = "test";
      cells.who.appendChild(b);
    }
    for (const [action, label] of ACTIONS) {
      entry.buttons[action] = button(label, (b) => steer(entry.s, action, b), false);
      cells.steer.appendChild(entry.buttons[action]);
    }
    cells.steer.appendChild(button("new link", () => reissue(entry.s), true));
    if (s.is_test) cells.steer.appendChild(button("delete", () => remove(entry.s), true));
    return entry;
  }

  function updateRow(entry, s) {
    entry.s = s;
    const c = entry.cells;
    c.phase.textContent = s.phase.replace(/_/g, " ");
    c.phase.className = "phase phase-" + s.phase;
    c.step.textContent = s.drive_label
      ?? `${s.step_key.replace(/^questionnaire:/, "")} (${s.step_index + 1} of ${s.n_steps})`;
    c.onStep.textContent = fmtS(s.time_on_step_s);
    c.connections.textContent = s.active ? String(s.connections) : "";
    c.lastInput.textContent = s.since_last_input_s == null ? "" : `${s.since_last_input_s.toFixed(1)} s ago`;
    c.speed.textContent = s.speed_mps == null ? "" : `${(s.speed_mps * 3.6).toFixed(0)} km/h`;
    c.pj.textContent = s.p_j == null ? "" : s.p_j.toFixed(2);
    c.missed.textContent = s.missed_deadlines == null ? "" : String(s.missed_deadlines);
    c.order.textContent = s.condition_order.join(" → ");
    c.alerts.textContent = s.alerts.join("; ");
    for (const [action, , phases] of ACTIONS) {
      entry.buttons[action].disabled = phases === null ? s.phase === "closed" : !phases.has(s.phase);
    }
    // A preview reads the page without connecting as the participant (no drive websocket, no view).
    const links = [anchor(s.preview, "preview", "preview")];
    if (s.viser_port != null) {
      links.push(" · ", anchor(`/viser-client/?websocket=ws://${location.hostname}:${s.viser_port}`, "watch"));
    }
    const key = `${s.preview}|${s.viser_port}`;
    if (c.links.dataset.key !== key) {
      c.links.dataset.key = key;
      c.links.replaceChildren(...links);
    }
  }

  function renderMonitor(m) {
    const body = document.querySelector("#monitor tbody");
    $("no-sessions").hidden = m.sessions.length > 0;
    const seen = new Set();
    for (const [i, s] of m.sessions.entries()) {
      seen.add(s.session_id);
      let entry = rows.get(s.session_id);
      if (!entry) {
        entry = makeRow(s);
        rows.set(s.session_id, entry);
      }
      updateRow(entry, s);
      // The server's order (newest first); a row already in its place is left alone.
      if (body.children[i] !== entry.tr) body.insertBefore(entry.tr, body.children[i] ?? null);
    }
    for (const [id, entry] of rows) {
      if (!seen.has(id)) {
        entry.tr.remove();
        rows.delete(id);
      }
    }
    const alerts = [...healthAlerts, ...m.alerts];
    for (const s of m.sessions) for (const a of s.alerts) alerts.push(`${s.participant_code}: ${a}`);
    const list = $("alerts");
    list.replaceChildren();
    for (const a of alerts.length ? alerts : [null]) {
      const li = document.createElement("li");
      li.textContent = a ?? "none";
      if (a === null) li.className = "none";
      list.appendChild(li);
    }
  }

  async function refreshMonitor() {
    try {
      const m = await call(`${api}/monitor`);
      debug.monitor = m;
      renderMonitor(m);
      $("monitor-updated").textContent = "updated " + new Date().toLocaleTimeString();
      debug.refreshes += 1;
      debug.lastError = null;
    } catch (e) {
      debug.lastError = String(e);
      $("monitor-updated").textContent = `not updated: ${e.message}`;
    }
  }

  async function refreshStudy() {
    try {
      await Promise.all([loadStudy(), loadHealth(), loadAudit()]);
    } catch (e) {
      debug.lastError = String(e);
    }
  }

  const all = linkUrls(null);
  $("all-csv").href = all.csv;
  $("all-sheet").href = all.sheet;
  refreshStudy().then(refreshMonitor);
  setInterval(refreshMonitor, MONITOR_MS);
  setInterval(refreshStudy, STUDY_MS);
})();
