// Participant page: the session's pages in protocol order. Consent and
// questionnaire pages are rendered from the instrument definition served by
// GET /api/p/{token}/step and submitted to /api/p/{token}/steps/{i}/answers
// (a 422 names each item's problem, shown next to it); drive pages show the
// viser driving view and send the driver's inputs. The page never learns a
// drive's condition (blinding).
//
// Keys are caught in the capture phase on this window and on the same-origin
// viser iframe, so viser's own camera controls (which use WASD/QE/arrows on
// `document`) never see them. The whole held-key set is sent on every change
// and as a 10 Hz heartbeat; the server releases the keys after a short silence.
"use strict";

(function () {
  const HEARTBEAT_MS = 100; // 10 Hz: well inside the server's dead-man timeout
  const RECONNECT_MIN_MS = 500;
  const RECONNECT_MAX_MS = 5000;
  // WebSocket close codes by which the server refuses the token.
  const REFUSAL_CODES = new Set([1008, 4401, 4403, 4404]);

  // KeyboardEvent.code values the server understands.
  const DRIVING_CODES = new Set([
    "ArrowUp", "KeyW", // throttle
    "ArrowDown", "KeyS", // brake
    "ArrowLeft", "KeyA", // lane change left
    "ArrowRight", "KeyD", // lane change right
  ]);
  // Also swallowed so viser's camera cannot fly up or down (it binds Q/E).
  const BLOCKED_CODES = new Set([...DRIVING_CODES, "KeyQ", "KeyE"]);

  // Gamepad mapping. Standard pads: RT (7) throttle, LT (6) brake, d-pad
  // left/right (14/15) or shoulders LB/RB (4/5) change lane. Wheels report a
  // non-standard mapping whose pedal axes differ by model, so the axes can be
  // chosen in the link: ?throttleAxis=2&brakeAxis=5&steerAxis=0. A pedal axis
  // runs from +1 (released) to -1 (pressed) unless &pedalInvert=0.
  const query = new URLSearchParams(location.search);
  const intParam = (name, fallback) => {
    const v = Number.parseInt(query.get(name) ?? "", 10);
    return Number.isFinite(v) ? v : fallback;
  };
  const PAD = {
    throttleButton: 7,
    brakeButton: 6,
    leftButtons: [14, 4],
    rightButtons: [15, 5],
    throttleAxis: intParam("throttleAxis", 2),
    brakeAxis: intParam("brakeAxis", 5),
    steerAxis: intParam("steerAxis", 0),
    pedalInvert: query.get("pedalInvert") !== "0",
    deadzone: 0.03, // triggers rest a little above zero on many pads
    steerThreshold: 0.5, // a steering wheel past half lock asks for a lane change
  };

  const token = decodeURIComponent(location.pathname.replace(/\/+$/, "").split("/").pop() || "");
  const $ = (id) => document.getElementById(id);
  const ui = {
    view: $("view"),
    mirrors: $("mirrors"),
    mirrorFrames: [$("view-rear"), $("view-left"), $("view-right")],
    placeholder: $("view-placeholder"),
    conn: $("conn"),
    trial: $("trial"),
    phase: $("phase"),
    gamepad: $("gamepad"),
    message: $("message"),
    trialEnd: $("trial-end"),
    trialEndText: $("trial-end-text"),
    continueBtn: $("continue"),
    continueError: $("continue-error"),
    refused: $("refused"),
    refusedText: $("refused-text"),
    page: $("page"),
    form: $("page-form"),
    pageProgress: $("page-progress"),
    pageTitle: $("page-title"),
    pageInstructions: $("page-instructions"),
    pageItems: $("page-items"),
    pageFormError: $("page-form-error"),
    pageSubmit: $("page-submit"),
    end: $("end"),
    endText: $("end-text"),
    trialEndTitle: $("trial-end-title"),
    help: $("help"),
    brief: $("brief"),
    takenOver: $("taken-over"),
    takenOverText: $("taken-over-text"),
    takeBack: $("take-back"),
  };
  // This page load's connection id: sent with the websocket, stored with every input, so the inputs
  // order by (connection id, seq) without the receive times. Reconnects of this page keep it.
  const PAGE_ID = [...crypto.getRandomValues(new Uint8Array(16))]
    .map((b) => b.toString(16).padStart(2, "0")).join("");
  const WS_CLOSE_SUPERSEDED = 4409; // a newer tab of this session has taken over the drive
  const READY_RESEND_MS = 1000; // while a drive waits, the page repeats "ready" at most this often
  const MIRROR_WAIT_MS = 30000; // "ready" waits this long at most for the mirrors to load
  const FORM_KINDS = new Set(["consent", "questionnaire"]);
  const DRIVE_KINDS = new Set(["practice", "trial"]);

  const PHASE_LABELS = {
    ready: "Get ready",
    driving: "Drive",
    pull_over: "Pulling over",
    paused: "Paused",
    trial_end: "Break",
    questionnaire: "Questions",
    done: "All done",
    held: "Stopped by the researcher",
    closed: "Session closed",
  };
  // ?preview=1: a researcher's read-only look at this page. It never opens the drive websocket nor the
  // driving view (either would count as the participant's connection) and never sends answers.
  const PREVIEW = query.get("preview") === "1";
  const PREVIEW_POLL_MS = 2000;

  const keysHeld = new Set();
  const padHeld = new Set();
  let padThrottle = null;
  let padBrake = null;
  let seq = 0;
  let ws = null;
  let wsOpen = false;
  let refused = false;
  let reconnectMs = RECONNECT_MIN_MS;
  let lastSentKey = "";
  let viserPort = null;
  let state = null;
  let continuePending = false;
  let step = null; // the current step as GET /step gave it
  let stepLoading = false;
  let formActive = false;
  let submitting = false;
  let lastReadyMs = 0;
  let takenOver = false; // another tab drives this session now
  let mirrorsSetMs = 0;

  // Exposed for the browser tests and for debugging in the console.
  const debug = {
    sent: 0, lastInput: null, state: null, wsOpen: false, iframeHooked: false,
    step: null, readySent: 0, formErrors: null, pageId: PAGE_ID, takenOver: false, viserChromeHidden: false,
    mirrorsLoaded: 0, pagehide: false,
  };
  window.tgldParticipant = debug;

  // ---- connection status and refusal -------------------------------------

  function setConn(kind, text) {
    ui.conn.className = "pill pill-" + kind;
    ui.conn.textContent = text;
  }

  function refuse(text) {
    refused = true;
    if (text) ui.refusedText.textContent = text;
    ui.refused.hidden = false;
    setConn("lost", "Not connected");
    if (ws) ws.close();
  }

  // ---- state from the server ---------------------------------------------

  function applyState(s) {
    state = s;
    debug.state = s;
    const phase = s.phase ?? "";
    ui.phase.textContent = PHASE_LABELS[phase] ?? phase.replace(/_/g, " ");
    if (phase === "closed" && !PREVIEW) {
      // Closed by the researcher, or this link replaced: say so, and stop reconnecting.
      ui.endText.textContent = s.message || "This session has been closed.";
      ui.end.hidden = false;
      ui.message.hidden = true;
      ui.trialEnd.hidden = true;
      hideForm();
      refused = true;
      setConn("lost", "Session closed");
      if (ws) ws.close();
      return;
    }
    // "Practice drive" or "Drive k of N"; the participant never sees the condition (blinding).
    // On the break screen the session is already at the next drive: say so.
    ui.trial.textContent = phase === "trial_end" && s.drive_label ? `Next: ${s.drive_label}` : (s.drive_label ?? "");
    // The server moved on (a drive ended, a reload elsewhere): show the page it is at now.
    if (!step || s.step_index !== step.index) loadStep();
    // A paused drive resumes like a start: once this page is ready and its main view has a client.
    if (phase === "ready" || phase === "paused") sendReady();
    // The speed is on the viser HUD (refreshed at 10 Hz, web_ui/view.py HUD_SPEED_HZ); the 5 Hz state is not repeated here.
    const msg = s.message ?? "";
    ui.message.textContent = msg;
    ui.message.hidden = msg === "" || phase === "trial_end" || phase === "done" || phase === "questionnaire";
    ui.message.classList.toggle("message-collision", Boolean(s.collision) && phase === "pull_over");
    const ended = phase === "trial_end";
    ui.trialEnd.hidden = !ended;
    showDriveHelp();
    if (ended) {
      // Which drive just ended (and how), and what comes next: the server's text names both.
      const label = s.ended_label || "";
      ui.trialEndTitle.textContent = !label ? "Break"
        : s.ended_outcome === "collision" ? `${label}: collision` : `${label} finished`;
      ui.trialEndText.textContent = msg || "Take a short break if you like, then press Continue.";
      if (!continuePending) ui.continueBtn.disabled = false;
    } else {
      continuePending = false;
      ui.continueError.hidden = true;
    }
    if (!PREVIEW) setViserPort(Number.isInteger(s.viser_port) ? s.viser_port : null);
  }

  // The controls are listed once: in the practice drive's card, else in the footer, on drive pages only.
  function showDriveHelp() {
    const phase = state ? state.phase : "";
    const onDrive = step && DRIVE_KINDS.has(step.kind) && !formActive
      && ["ready", "driving", "paused", "pull_over"].includes(phase);
    const practice = onDrive && step.kind === "practice";
    ui.brief.hidden = !practice;
    ui.help.hidden = !onDrive || practice;
  }

  // Instrument texts come from YAML block scalars, whose line breaks fall mid-sentence: a blank line
  // separates paragraphs, a single line break is a space.
  function paragraphs(text) {
    return (text || "").split(/\n\s*\n/).map((p) => p.replace(/\s*\n\s*/g, " ").trim()).filter(Boolean);
  }

  // A waiting drive starts once the page says its driving view has loaded (the server also
  // waits for the view's own browser client), so no clock runs while the page is still loading.
  function sendReady() {
    if (!debug.iframeHooked || !ws || ws.readyState !== WebSocket.OPEN) return;
    // The mirrors belong to the driver's view too: a drive starts with them loaded (the server itself
    // waits only for the main view's client, so a mirror can never hold a drive up for good).
    if (debug.mirrorsLoaded < ui.mirrorFrames.length && performance.now() - mirrorsSetMs < MIRROR_WAIT_MS) return;
    if (!step || !DRIVE_KINDS.has(step.kind)) return;
    const now = performance.now();
    if (now - lastReadyMs < READY_RESEND_MS) return;
    lastReadyMs = now;
    ws.send(JSON.stringify({ type: "ready" }));
    debug.readySent += 1;
  }

  // ---- steps: questionnaire pages, drives, the end ---------------------------

  async function loadStep() {
    if (stepLoading || refused) return;
    stepLoading = true;
    try {
      const r = await fetch(`/api/p/${encodeURIComponent(token)}/step`, { cache: "no-store" });
      if (r.status === 403 || r.status === 404) {
        refuse(await refusalText(r));
        return;
      }
      if (!r.ok) throw new Error(`server answered ${r.status}`);
      renderStep(await r.json());
    } catch (err) {
      console.warn("tgld: could not load the page", err);
      setTimeout(loadStep, RECONNECT_MIN_MS);
    } finally {
      stepLoading = false;
    }
  }

  function renderStep(st) {
    const same = step && step.index === st.index && step.kind === st.kind;
    step = st;
    debug.step = st;
    ui.end.hidden = st.kind !== "end";
    if (st.kind === "end") {
      ui.endText.textContent = st.message || "The study is complete.";
      hideForm();
      return;
    }
    if (FORM_KINDS.has(st.kind)) {
      if (!same || !formActive) renderForm(st);
      return;
    }
    hideForm();
    showDriveHelp();
    if (state && state.phase === "ready") sendReady();
  }

  function hideForm() {
    formActive = false;
    ui.page.hidden = true;
    showDriveHelp();
  }

  function el(tag, attrs, text) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v !== undefined && v !== null && v !== false) e.setAttribute(k, v === true ? "" : String(v));
    }
    if (text !== undefined) e.textContent = text;
    return e;
  }

  function renderForm(st) {
    const ins = st.instrument;
    releaseAllKeys();
    formActive = true;
    ui.pageProgress.textContent = `Page ${st.index + 1} of ${st.n_steps}`;
    ui.pageTitle.textContent = ins.title;
    ui.pageInstructions.replaceChildren(...paragraphs(ins.instructions).map((p) => el("p", {}, p)));
    ui.pageItems.replaceChildren(...ins.items.map((item) => renderItem(ins, item)));
    ui.pageFormError.hidden = true;
    ui.pageSubmit.disabled = false;
    ui.pageSubmit.textContent = st.kind === "consent" ? "I agree, continue" : "Continue";
    ui.page.hidden = false;
    ui.page.scrollTop = 0;
    debug.formErrors = null;
  }

  function renderItem(ins, item) {
    const box = el("fieldset", { class: "item", id: `item-${item.id}`, "data-item": item.id, "data-type": item.type });
    const errId = `err-${item.id}`;
    box.append(el("legend", {}, item.text + (item.required === false ? " (optional)" : "")));
    const name = `a-${item.id}`;
    if (item.type === "likert") {
      const sc = ins.scale;
      const row = el("div", { class: "likert", role: "radiogroup" });
      for (let v = sc.min; v < sc.min + sc.points; v += 1) {
        const lab = el("label");
        const input = el("input", { type: "radio", name, value: v, "aria-describedby": errId });
        lab.append(input, el("span", { class: "num" }, String(v)), el("span", {}, (sc.anchors || {})[String(v)] || ""));
        row.append(lab);
      }
      box.append(row);
    } else if (item.type === "choice") {
      const list = el("div", { class: "choices", role: "radiogroup" });
      for (const opt of item.options) {
        const lab = el("label");
        lab.append(el("input", { type: "radio", name, value: opt.value, "aria-describedby": errId }), ` ${opt.label}`);
        list.append(lab);
      }
      box.append(list);
    } else if (item.type === "number") {
      // A text box, not type=number: the server's messages explain a malformed entry instead of the
      // browser silently dropping it.
      const input = el("input", { type: "text", inputmode: item.integer ? "numeric" : "decimal", name,
        id: `in-${item.id}`, autocomplete: "off", "aria-describedby": errId });
      box.append(input);
      if (item.unit) box.append(el("span", { class: "unit" }, item.unit));
    } else if (item.type === "text") {
      box.append(el("textarea", { name, id: `in-${item.id}`, maxlength: item.max_length, "aria-describedby": errId }));
    } else if (item.type === "checkbox") {
      const lab = el("label");
      lab.append(el("input", { type: "checkbox", name, "aria-describedby": errId }), " Yes");
      box.append(lab);
    }
    box.append(el("p", { class: "error", id: errId, role: "alert", hidden: true }));
    return box;
  }

  function collectAnswers() {
    const answers = {};
    for (const box of ui.pageItems.querySelectorAll("[data-item]")) {
      const id = box.dataset.item;
      const type = box.dataset.type;
      const name = `a-${id}`;
      if (type === "likert" || type === "choice") {
        const checked = box.querySelector(`input[name="${name}"]:checked`);
        if (checked) answers[id] = type === "likert" ? Number(checked.value) : checked.value;
      } else if (type === "checkbox") {
        answers[id] = box.querySelector(`input[name="${name}"]`).checked;
      } else {
        const v = box.querySelector(`[name="${name}"]`).value;
        if (v.trim() !== "") answers[id] = v;
      }
    }
    return answers;
  }

  function showErrors(errors) {
    debug.formErrors = errors;
    let first = null;
    for (const box of ui.pageItems.querySelectorAll("[data-item]")) {
      const msg = errors[box.dataset.item];
      const p = box.querySelector(".error");
      box.classList.toggle("invalid", Boolean(msg));
      p.textContent = msg || "";
      p.hidden = !msg;
      if (msg && !first) first = box;
    }
    const known = new Set([...ui.pageItems.querySelectorAll("[data-item]")].map((b) => b.dataset.item));
    const other = Object.entries(errors).filter(([k]) => !known.has(k)).map(([, v]) => v);
    ui.pageFormError.textContent = other.length ? other.join(" ") : "Please check the answers marked in red.";
    ui.pageFormError.hidden = false;
    (first || ui.pageFormError).scrollIntoView({ block: "center" });
  }

  ui.form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    if (PREVIEW) {
      ui.pageFormError.textContent = "Preview: answers are not sent.";
      ui.pageFormError.hidden = false;
      return;
    }
    if (submitting || !step) return;
    submitting = true;
    ui.pageSubmit.disabled = true;
    const index = step.index;
    try {
      const r = await fetch(`/api/p/${encodeURIComponent(token)}/steps/${index}/answers`, {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ answers: collectAnswers() }),
      });
      if (r.status === 422) {
        const body = await r.json().catch(() => ({}));
        showErrors(body.errors || { _form: body.detail || "Please check your answers." });
        return;
      }
      if (r.status === 403 || r.status === 404) {
        refuse(await refusalText(r));
        return;
      }
      if (!r.ok && r.status !== 409) throw new Error(`server answered ${r.status}`);
      // Stored (or the session had moved on: 409): show whatever page the session is at now.
      formActive = false;
      step = null;
      await loadStep();
    } catch (err) {
      ui.pageFormError.textContent = "Could not send your answers: " + err.message + ". Please try again.";
      ui.pageFormError.hidden = false;
    } finally {
      submitting = false;
      ui.pageSubmit.disabled = false;
    }
  });

  // The views are reached through the app's own proxy with this page's token (the viser ports
  // listen on the server's loopback only); the role picks the camera (main view or a mirror).
  function viewUrl(role) {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const upstream = `${scheme}://${location.host}/view/${encodeURIComponent(token)}/${role}/ws`;
    // The viser client takes its server from the `websocket` search parameter.
    return `/viser-client/?websocket=${encodeURIComponent(upstream)}`;
  }

  function setViserPort(port) {
    if (port === viserPort) return;
    viserPort = port;
    if (port === null) {
      ui.view.hidden = true;
      ui.mirrors.hidden = true;
      ui.placeholder.hidden = false;
      ui.view.removeAttribute("src");
      for (const m of ui.mirrorFrames) m.removeAttribute("src");
      debug.iframeHooked = false;
      return;
    }
    ui.view.src = viewUrl("main");
    debug.mirrorsLoaded = 0;
    mirrorsSetMs = performance.now();
    for (const m of ui.mirrorFrames) m.src = viewUrl(m.dataset.role);
    ui.view.hidden = false;
    ui.mirrors.hidden = false;
    ui.placeholder.hidden = true;
  }

  async function fetchState() {
    let r;
    try {
      r = await fetch(`/api/p/${encodeURIComponent(token)}/state`, { cache: "no-store" });
    } catch (err) {
      setConn("lost", "Server unreachable");
      return false;
    }
    if (r.status === 403 || r.status === 404 || r.status === 401) {
      refuse(await refusalText(r));
      return false;
    }
    if (!r.ok) {
      setConn("lost", `Server error ${r.status}`);
      return false;
    }
    applyState(await r.json());
    return true;
  }

  async function refusalText(r) {
    try {
      const body = await r.json();
      if (typeof body.detail === "string" && body.detail) return body.detail;
    } catch (err) {
      // Not JSON: keep the default text.
    }
    return null;
  }

  // ---- websocket -----------------------------------------------------------

  function connect() {
    if (refused || takenOver) return;
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const sock = new WebSocket(`${scheme}://${location.host}/ws/p/${encodeURIComponent(token)}?page=${PAGE_ID}`);
    ws = sock;
    setConn("connecting", wsOpen ? "Reconnecting…" : "Connecting…");
    sock.onopen = () => {
      wsOpen = true;
      debug.wsOpen = true;
      reconnectMs = RECONNECT_MIN_MS;
      setConn("connected", "Connected");
      lastSentKey = ""; // resend the held set at once
      sendInput(true);
    };
    sock.onmessage = (ev) => {
      // A socket this page has replaced (a reconnect) may still speak, even to say it was taken over
      // (by this very page): only the current socket counts.
      if (ws !== sock) return;
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch (err) {
        console.warn("tgld: ignoring a non-JSON message", err);
        return;
      }
      if (msg.type === "state") applyState(msg);
      else if (msg.type === "superseded") showTakenOver(msg.message);
      else if (msg.type === "error" && msg.refused) refuse(msg.message);
    };
    sock.onclose = (ev) => {
      wsOpen = false;
      debug.wsOpen = false;
      if (ws !== sock) return;
      ws = null;
      if (REFUSAL_CODES.has(ev.code)) {
        refuse(ev.reason || null);
        return;
      }
      if (ev.code === WS_CLOSE_SUPERSEDED) {
        showTakenOver(ev.reason || null);
        return;
      }
      if (refused || takenOver) return;
      setConn("lost", "Connection lost — reconnecting…");
      setTimeout(async () => {
        // A fresh GET tells a refused token apart from a network blip.
        if (await fetchState()) connect();
        else if (!refused) setTimeout(connect, reconnectMs);
      }, reconnectMs);
      reconnectMs = Math.min(RECONNECT_MAX_MS, reconnectMs * 2);
    };
  }

  // One driver: the newest tab of a session drives; this one stops sending and says where it went.
  function showTakenOver(text) {
    takenOver = true;
    debug.takenOver = true;
    keysHeld.clear();
    if (text) ui.takenOverText.textContent = text;
    ui.takenOver.hidden = false;
    setConn("lost", "Driving in another tab");
    if (ws) ws.close();
    // Let the views go: an old tab's main view would still count as the session's view (and its four
    // software-WebGL canvases slow the tab that drives now).
    setViserPort(null);
  }

  ui.takeBack.addEventListener("click", () => location.reload());

  // ---- input ---------------------------------------------------------------

  function heldList() {
    const all = new Set([...keysHeld, ...padHeld]);
    return [...all].sort();
  }

  function round2(v) {
    return v === null ? null : Math.round(v * 100) / 100;
  }

  function sendInput(force) {
    const held = heldList();
    const throttle = round2(padThrottle);
    const brake = round2(padBrake);
    const key = JSON.stringify([held, throttle, brake]);
    if (!force && key === lastSentKey) return;
    lastSentKey = key;
    if (takenOver || !ws || ws.readyState !== WebSocket.OPEN) return;
    const msg = {
      type: "input",
      held,
      throttle,
      brake,
      client_ts_ms: performance.timeOrigin + performance.now(),
      seq: ++seq,
    };
    ws.send(JSON.stringify(msg));
    debug.sent += 1;
    debug.lastInput = msg;
  }

  function onKeyDown(ev) {
    // On a questionnaire page the keys belong to the form (typing a "w" in a text box, arrows in radios).
    if (formActive || !BLOCKED_CODES.has(ev.code) || ev.ctrlKey || ev.metaKey || ev.altKey) return;
    ev.preventDefault();
    ev.stopPropagation();
    if (DRIVING_CODES.has(ev.code) && !keysHeld.has(ev.code)) {
      keysHeld.add(ev.code);
      sendInput(false);
    }
  }

  function onKeyUp(ev) {
    if (formActive && !keysHeld.has(ev.code)) return;
    if (!BLOCKED_CODES.has(ev.code)) return;
    ev.preventDefault();
    ev.stopPropagation();
    if (keysHeld.delete(ev.code)) sendInput(false);
  }

  function releaseAllKeys() {
    if (keysHeld.size === 0) return;
    keysHeld.clear();
    sendInput(false);
  }

  function hookWindow(win) {
    win.addEventListener("keydown", onKeyDown, { capture: true });
    win.addEventListener("keyup", onKeyUp, { capture: true });
  }

  hookWindow(window);
  // A blur swallows the key-ups. Moving focus into the iframe also blurs this
  // window, but the iframe's key-ups reach us, so only clear when focus left
  // the page entirely (hasFocus() covers nested frames).
  const clearIfUnfocused = () => setTimeout(() => {
    if (!document.hasFocus()) releaseAllKeys();
  }, 0);
  window.addEventListener("blur", clearIfUnfocused);
  document.addEventListener("visibilitychange", () => {
    if (document.hidden) releaseAllKeys();
  });

  ui.view.addEventListener("load", () => {
    const win = ui.view.contentWindow;
    if (!win || !ui.view.getAttribute("src")) return;
    try {
      hookWindow(win);
      win.addEventListener("blur", clearIfUnfocused);
      hideViserChrome(win.document);
      debug.iframeHooked = true;
      if (state && (state.phase === "ready" || state.phase === "paused")) sendReady();
    } catch (err) {
      // Cross-origin: the server must serve the viser client itself.
      console.error("tgld: cannot catch keys in the driving view (not same-origin)", err);
    }
  });

  // viser's own controls are not the participant's: its toasts ("Software WebGL rendering detected"),
  // the share and settings buttons of its panel and the panel's "Connected" title (our top bar shows the
  // connection) are hidden. The iframe is same-origin, so a style sheet goes into its document.
  const VISER_CHROME_CSS = `
    .mantine-Notifications-root { display: none !important; }
    .mantine-ActionIcon-root { display: none !important; }
    [data-tgld-hidden] { visibility: hidden !important; }
  `;

  let chromeTimer = null;

  function hideViserChrome(doc) {
    const style = doc.createElement("style");
    style.textContent = VISER_CHROME_CSS;
    doc.head.append(style);
    const hideTitle = () => {
      for (const e of doc.querySelectorAll("div")) {
        if (e.children.length === 0 && e.textContent.trim() === "Connected" && !e.dataset.tgldHidden) {
          e.dataset.tgldHidden = "1";
        }
      }
    };
    // viser renders the panel after its websocket opens, and again on reconnects: look once a second
    // (a MutationObserver would rescan on every HUD update).
    hideTitle();
    if (chromeTimer !== null) clearInterval(chromeTimer);
    chromeTimer = setInterval(hideTitle, 1000);
    debug.viserChromeHidden = true;
  }

  // A mirror shows only the picture: viser's panels and toasts are hidden in it. Keys that reach
  // it (it takes no focus, but a script may) are caught as in the main view.
  const MIRROR_STYLE = "body * { visibility: hidden !important; } canvas { visibility: visible !important; }";
  for (const m of ui.mirrorFrames) {
    m.addEventListener("load", () => {
      const win = m.contentWindow;
      if (!win || !m.getAttribute("src")) return;
      try {
        hookWindow(win);
        const style = win.document.createElement("style");
        style.textContent = MIRROR_STYLE;
        win.document.head.appendChild(style);
        debug.mirrorsLoaded += 1;
        if (state && (state.phase === "ready" || state.phase === "paused")) sendReady();
      } catch (err) {
        console.error("tgld: cannot prepare a mirror (not same-origin)", err);
      }
    });
  }

  // Leaving the page (a reload, a closed tab, a link): close the socket now, so the server pauses
  // the world at once rather than when the browser gets round to it. A page restored from the
  // back-forward cache connects again and resumes like a start.
  window.addEventListener("pagehide", () => {
    debug.pagehide = true;
    if (ws) {
      const sock = ws;
      ws = null;
      sock.close(1000, "pagehide");
    }
  });
  window.addEventListener("pageshow", (ev) => {
    if (ev.persisted && !ws && !refused) connect();
  });

  // ---- gamepad -------------------------------------------------------------

  function pedal(v) {
    if (typeof v !== "number" || !Number.isFinite(v)) return 0;
    const x = PAD.pedalInvert ? (1 - v) / 2 : v;
    return Math.min(1, Math.max(0, x < PAD.deadzone ? 0 : x));
  }

  function trigger(b) {
    const v = b ? b.value : 0;
    return v < PAD.deadzone ? 0 : Math.min(1, v);
  }

  function pressed(pad, indices) {
    return indices.some((i) => pad.buttons[i] && pad.buttons[i].pressed);
  }

  function pollGamepad() {
    const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter((p) => p && p.connected) : [];
    const pad = pads[0];
    padHeld.clear();
    if (!pad) {
      padThrottle = null;
      padBrake = null;
      ui.gamepad.hidden = true;
    } else {
      ui.gamepad.hidden = false;
      ui.gamepad.textContent = "🎮 " + pad.id.slice(0, 32);
      let left = pressed(pad, PAD.leftButtons);
      let right = pressed(pad, PAD.rightButtons);
      if (pad.mapping === "standard") {
        padThrottle = trigger(pad.buttons[PAD.throttleButton]);
        padBrake = trigger(pad.buttons[PAD.brakeButton]);
      } else {
        padThrottle = pedal(pad.axes[PAD.throttleAxis]);
        padBrake = pedal(pad.axes[PAD.brakeAxis]);
        const steer = pad.axes[PAD.steerAxis] ?? 0;
        left = left || steer < -PAD.steerThreshold;
        right = right || steer > PAD.steerThreshold;
      }
      // Lane changes from the pad travel as the arrow codes the server already knows.
      if (left) padHeld.add("ArrowLeft");
      if (right) padHeld.add("ArrowRight");
    }
    sendInput(false);
    requestAnimationFrame(pollGamepad);
  }

  // ---- trial end -----------------------------------------------------------

  ui.continueBtn.addEventListener("click", async () => {
    if (PREVIEW) {
      ui.continueError.textContent = "Preview: the session is not moved on.";
      ui.continueError.hidden = false;
      return;
    }
    continuePending = true;
    ui.continueBtn.disabled = true;
    ui.continueError.hidden = true;
    try {
      const r = await fetch(`/api/p/${encodeURIComponent(token)}/next`, { method: "POST" });
      if (r.status === 403 || r.status === 404) {
        refuse(await refusalText(r));
        return;
      }
      if (!r.ok) throw new Error((await refusalText(r)) || `server answered ${r.status}`);
      // The answer is the new state, flat or as {accepted, state}; a refused continue keeps the panel.
      const body = await r.json().catch(() => null);
      const next = body && typeof body.phase === "string" ? body
        : body && body.state && typeof body.state.phase === "string" ? body.state : null;
      if (body && body.accepted === false) throw new Error("the session is not ready to continue yet");
      if (next) applyState(next);
      else ui.trialEnd.hidden = true;
    } catch (err) {
      continuePending = false;
      ui.continueBtn.disabled = false;
      ui.continueError.textContent = "Could not continue: " + err.message + ". Please try again.";
      ui.continueError.hidden = false;
    }
  });

  // ---- start ---------------------------------------------------------------

  async function firstContact() {
    if (await fetchState()) {
      await loadStep();
      connect();
    }
    else if (!refused) setTimeout(firstContact, RECONNECT_MAX_MS);
  }

  if (!token) {
    refuse("This page needs your personal session link.");
  } else if (PREVIEW) {
    document.body.classList.add("preview");
    const poll = async () => {
      if (await fetchState()) setConn("connecting", "Preview (read-only): not connected as the participant");
    };
    poll().then(loadStep);
    setInterval(poll, PREVIEW_POLL_MS);
  } else {
    window.focus();
    setInterval(() => sendInput(true), HEARTBEAT_MS);
    requestAnimationFrame(pollGamepad);
    firstContact();
  }
})();
