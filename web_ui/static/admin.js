// Admin page: create sessions, watch their phases live, list a session's trials, download the exports.
// The browser sends the HTTP Basic login it gave for /admin with every same-origin request below.
(() => {
  "use strict";

  const REFRESH_MS = 2000; // sessions and the selected session's trials are polled this often
  const $ = (id) => document.getElementById(id);
  const ui = {
    health: $("health"), form: $("create-form"), code: $("participant-code"), study: $("study-name"),
    createError: $("create-error"), created: $("created"), createdLink: $("created-link"), copy: $("copy-btn"),
    sessions: document.querySelector("#sessions tbody"), noSessions: $("no-sessions"),
    updated: $("sessions-updated"), trialsSection: $("trials-section"), trialsSession: $("trials-session"),
    trials: document.querySelector("#trials tbody"), exports: $("exports"),
  };
  let selected = null; // session id whose trials are shown
  const debug = { refreshes: 0, lastError: null };
  window.tgldAdmin = debug;

  const { call: api, cell } = window.tgldPage; // auth.js

  // ---- studies ----------------------------------------------------------------------

  async function loadStudies() {
    const showDemo = $("show-demo").checked;
    const list = await api(`/api/admin/studies?include_demo=${showDemo}`);
    const body = document.querySelector("#studies tbody");
    body.replaceChildren();
    $("no-studies").hidden = list.length > 0;
    for (const s of list) {
      const tr = document.createElement("tr");
      tr.dataset.studyId = String(s.study_id);
      const name = cell(tr, "");
      const a = document.createElement("a");
      a.href = `/admin/studies/${s.study_id}`;
      a.textContent = s.name + (s.is_demo ? " (demo)" : "");
      name.appendChild(a);
      cell(tr, s.description);
      cell(tr, s.protocol_id == null ? "" : `${s.protocol_id} v${s.protocol_version}`);
      cell(tr, s.counterbalancing ?? "");
      cell(tr, String(s.sessions));
      cell(tr, String(s.completed));
      cell(tr, s.target_n == null ? "" : String(s.target_n));
      body.appendChild(tr);
    }
  }

  $("show-demo").addEventListener("change", () => loadStudies().catch((e) => { debug.lastError = String(e); }));

  $("study-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const err = $("study-error");
    err.hidden = true;
    const target = $("new-study-target").value;
    try {
      const made = await api("/api/admin/studies", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify({
          name: $("new-study-name").value.trim(),
          description: $("new-study-description").value.trim(),
          target_n: target ? Number.parseInt(target, 10) : null,
          is_demo: $("new-study-demo").checked,
        }),
      });
      location.href = `/admin/studies/${made.study_id}`;
    } catch (e) {
      err.textContent = `Could not create the study: ${e.message}`;
      err.hidden = false;
    }
  });

  // Replays too are reached through the app's admin-only proxy, by trial id.
  function replayUrl(trialId) {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const upstream = `${scheme}://${location.host}/admin/replay/${encodeURIComponent(trialId)}/ws`;
    return `/viser-client/?websocket=${encodeURIComponent(upstream)}`;
  }

  function spectatorUrl(participantLink) {
    const token = participantLink.split("/").pop();
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const upstream = `${scheme}://${location.host}/admin/view/${encodeURIComponent(token)}/ws`;
    return `/viser-client/?websocket=${encodeURIComponent(upstream)}`;
  }

  function anchor(href, text) {
    const a = document.createElement("a");
    a.href = href;
    a.target = "_blank";
    a.rel = "noopener";
    a.textContent = text;
    return a;
  }

  async function replay(trialId, button) {
    button.disabled = true;
    try {
      const r = await api(`/api/admin/trials/${encodeURIComponent(trialId)}/replay`, { method: "POST" });
      debug.lastReplay = r;
      window.open(replayUrl(trialId), "_blank", "noopener");
    } catch (err) {
      alert(`Could not replay the trial: ${err.message}`);
    } finally {
      button.disabled = false;
    }
  }

  function fmtTime(iso) {
    if (!iso) return "";
    const d = new Date(iso.endsWith("Z") || iso.includes("+") ? iso : iso + "Z");
    return d.toLocaleString();
  }

  function renderSessions(list) {
    ui.sessions.replaceChildren();
    ui.noSessions.hidden = list.length > 0;
    for (const s of list) {
      const tr = document.createElement("tr");
      tr.dataset.sessionId = String(s.session_id);
      if (s.session_id === selected) tr.className = "selected";
      cell(tr, String(s.session_id));
      const who = cell(tr, s.participant_code);
      if (s.is_test) {
        const badge = document.createElement("span");
        badge.className = "badge";
        badge.textContent = "test";
        who.appendChild(badge);
      }
      const studyCell = cell(tr, "");
      const sa = document.createElement("a");
      sa.href = `/admin/studies/${s.study_id}`;
      sa.textContent = s.study;
      studyCell.appendChild(sa);
      cell(tr, s.phase.replace(/_/g, " "), "phase-" + s.phase);
      cell(tr, String(s.current_step));
      cell(tr, s.condition_order.join(" → "));
      cell(tr, `${s.gamma.toFixed(2)} (${s.gamma_source})`);
      cell(tr, s.style_label ?? "");
      cell(tr, s.active ? "yes" : "");
      const link = cell(tr, "");
      // A read-only preview: it never connects as the participant (no drive websocket, no view).
      link.appendChild(anchor(`${s.link}?preview=1`, "preview"));
      if (s.viser_port != null) {
        // The session's own view: the researcher sees what the participant sees, live, through the
        // app's admin-only proxy (the view's port listens on the server's loopback only).
        link.append(" · ");
        link.appendChild(anchor(spectatorUrl(s.link), "watch"));
      }
      const tcell = cell(tr, "");
      const b = document.createElement("button");
      b.type = "button";
      b.textContent = "trials";
      b.addEventListener("click", () => { selected = s.session_id; refresh(); });
      tcell.appendChild(b);
      ui.sessions.appendChild(tr);
    }
  }

  function renderTrials(list) {
    ui.trials.replaceChildren();
    for (const t of list) {
      const tr = document.createElement("tr");
      cell(tr, fmtTime(t.started_at));
      cell(tr, t.kind ?? "");
      cell(tr, t.step_key ?? "");
      cell(tr, String(t.attempt));
      cell(tr, t.condition);
      cell(tr, t.gamma.toFixed(2));
      cell(tr, t.status);
      cell(tr, t.end_reason ?? "");
      cell(tr, String(t.ticks));
      cell(tr, String(t.missed_deadlines));
      cell(tr, t.trust_score_normalised == null ? "" : `${t.trust_score_normalised.toFixed(2)} (${t.trust_group})`);
      const b = document.createElement("button");
      b.type = "button";
      b.textContent = "replay";
      b.dataset.trialId = t.trial_id;
      b.addEventListener("click", () => replay(t.trial_id, b));
      const td = cell(tr, "");
      td.appendChild(b);
      const timeline = anchor(`/admin/replay?trial=${encodeURIComponent(t.trial_id)}`, "timeline");
      timeline.className = "timeline-link";
      td.append(" ", timeline);
      ui.trials.appendChild(tr);
    }
  }

  async function refresh() {
    try {
      const health = await api("/healthz");
      ui.health.textContent = `${health.status} · ${health.active_sessions} active`;
      ui.health.className = "pill " + (health.status === "ok" ? "pill-ok" : "pill-bad");
      renderSessions(await api("/api/admin/sessions"));
      ui.updated.textContent = "updated " + new Date().toLocaleTimeString();
      if (selected !== null) {
        ui.trialsSection.hidden = false;
        ui.trialsSession.textContent = String(selected);
        renderTrials(await api(`/api/admin/sessions/${selected}/trials`));
      }
      debug.refreshes += 1;
      debug.lastError = null;
    } catch (err) {
      debug.lastError = String(err);
      ui.health.textContent = "unreachable";
      ui.health.className = "pill pill-bad";
    }
  }

  async function loadExports() {
    const { tables } = await api("/api/admin/export");
    ui.exports.replaceChildren();
    for (const [name, what] of Object.entries(tables)) {
      const li = document.createElement("li");
      const a = document.createElement("a");
      a.href = `/api/admin/export/${encodeURIComponent(name)}.csv`;
      a.textContent = `${name}.csv`;
      a.dataset.table = name;
      li.append(a, ` — ${what}`);
      ui.exports.appendChild(li);
    }
  }

  // The dataset zip of one study, or of every study when the field is empty (demo studies are left out).
  const zipStudy = $("zip-study");
  zipStudy.addEventListener("input", () => {
    const name = zipStudy.value.trim();
    $("zip-link").href = name ? `/api/admin/export.zip?study=${encodeURIComponent(name)}` : "/api/admin/export.zip";
  });

  ui.form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    ui.createError.hidden = true;
    ui.created.hidden = true; // a failed create must not leave the previous session's link on show
    ui.createdLink.removeAttribute("href");
    ui.createdLink.textContent = "";
    try {
      const made = await api("/api/admin/sessions", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ participant_code: ui.code.value.trim(), study: ui.study.value.trim() }),
      });
      ui.createdLink.href = made.link;
      ui.createdLink.textContent = new URL(made.link, location.href).href;
      ui.created.hidden = false;
      ui.code.value = "";
      selected = made.session_id;
      await refresh();
    } catch (err) {
      ui.createError.textContent = `Could not create the session: ${err.message}`;
      ui.createError.hidden = false;
    }
  });

  ui.copy.addEventListener("click", () => navigator.clipboard?.writeText(ui.createdLink.textContent));

  loadExports().catch((err) => { debug.lastError = String(err); });
  loadStudies().catch((err) => { debug.lastError = String(err); });
  refresh();
  setInterval(refresh, REFRESH_MS);
})();
