// Login page: POST /api/auth/login, then go on to ?next= (only a path of this site) or /admin.
(() => {
  "use strict";
  const $ = (id) => document.getElementById(id);

  // An open redirect would let a phishing link log the admin in and send them elsewhere: only "/path" is followed.
  function safeNext() {
    const next = new URLSearchParams(location.search).get("next") || "/admin";
    if (!next.startsWith("/") || next.startsWith("//") || next.startsWith("/\\")) return "/admin";
    return next;
  }

  $("login-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const err = $("login-error");
    err.hidden = true;
    $("login-btn").disabled = true;
    try {
      const r = await fetch("/api/auth/login", {
        method: "POST",
        credentials: "same-origin",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ username: $("username").value, password: $("password").value }),
      });
      if (r.ok) {
        location.assign(safeNext());
        return;
      }
      const body = await r.json().catch(() => ({}));
      let msg = typeof body.detail === "string" ? body.detail : `login failed (HTTP ${r.status})`;
      if (r.status === 422) msg = "enter a user name and a password";
      err.textContent = msg;
      err.hidden = false;
      $("password").value = "";
      $("password").focus();
    } catch (e) {
      err.textContent = `the server cannot be reached: ${e.message}`;
      err.hidden = false;
    } finally {
      $("login-btn").disabled = false;
    }
  });
})();
