// Participant page: shows the viser driving view and sends the driver's inputs.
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
  };

  const PHASE_LABELS = {
    ready: "Get ready",
    driving: "Drive",
    pull_over: "Pulling over",
    paused: "Paused",
    trial_end: "Trial finished",
    questionnaire: "Questionnaire",
    done: "All done — thank you!",
  };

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

  // Exposed for the browser tests and for debugging in the console.
  const debug = { sent: 0, lastInput: null, state: null, wsOpen: false, iframeHooked: false };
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
    // trial_index counts from 0; the participant never sees the condition (blinding).
    const ofN = Number.isInteger(s.n_trials) ? ` of ${s.n_trials}` : "";
    ui.trial.textContent = Number.isInteger(s.trial_index) ? `Trial ${s.trial_index + 1}${ofN}` : "";
    // The speed is on the viser HUD (60 Hz); the 5 Hz state is not repeated here.
    const msg = s.message ?? "";
    ui.message.textContent = msg;
    ui.message.hidden = msg === "" || phase === "trial_end";
    const ended = phase === "trial_end";
    ui.trialEnd.hidden = !ended;
    if (ended) {
      ui.trialEndText.textContent = msg || "Thank you. Take a short break if you like, then continue.";
      if (!continuePending) ui.continueBtn.disabled = false;
    } else {
      continuePending = false;
      ui.continueError.hidden = true;
    }
    setViserPort(Number.isInteger(s.viser_port) ? s.viser_port : null);
  }

  function setViserPort(port) {
    if (port === viserPort) return;
    viserPort = port;
    if (port === null) {
      ui.view.hidden = true;
      ui.placeholder.hidden = false;
      ui.view.removeAttribute("src");
      debug.iframeHooked = false;
      return;
    }
    // The viser client takes its server from the `websocket` search parameter.
    ui.view.src = `/viser-client/?websocket=ws://${location.hostname}:${port}`;
    ui.view.hidden = false;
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
    if (refused) return;
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const sock = new WebSocket(`${scheme}://${location.host}/ws/p/${encodeURIComponent(token)}`);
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
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch (err) {
        console.warn("tgld: ignoring a non-JSON message", err);
        return;
      }
      if (msg.type === "state") applyState(msg);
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
      if (refused) return;
      setConn("lost", "Connection lost — reconnecting…");
      setTimeout(async () => {
        // A fresh GET tells a refused token apart from a network blip.
        if (await fetchState()) connect();
        else if (!refused) setTimeout(connect, reconnectMs);
      }, reconnectMs);
      reconnectMs = Math.min(RECONNECT_MAX_MS, reconnectMs * 2);
    };
  }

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
    if (!ws || ws.readyState !== WebSocket.OPEN) return;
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
    if (!BLOCKED_CODES.has(ev.code) || ev.ctrlKey || ev.metaKey || ev.altKey) return;
    ev.preventDefault();
    ev.stopPropagation();
    if (DRIVING_CODES.has(ev.code) && !keysHeld.has(ev.code)) {
      keysHeld.add(ev.code);
      sendInput(false);
    }
  }

  function onKeyUp(ev) {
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
      debug.iframeHooked = true;
    } catch (err) {
      // Cross-origin: the server must serve the viser client itself.
      console.error("tgld: cannot catch keys in the driving view (not same-origin)", err);
    }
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
    if (await fetchState()) connect();
    else if (!refused) setTimeout(firstContact, RECONNECT_MAX_MS);
  }

  if (!token) {
    refuse("This page needs your personal session link.");
  } else {
    window.focus();
    setInterval(() => sendInput(true), HEARTBEAT_MS);
    requestAnimationFrame(pollGamepad);
    firstContact();
  }
})();
