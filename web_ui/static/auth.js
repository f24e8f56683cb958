// Shared by the admin pages (load it before the page's own script): the CSRF token and the logout button,
// and the small helpers every admin page uses (window.tgldPage: a JSON call with readable errors, a table cell).
//
// It wraps window.fetch so every same-origin request of the page carries X-CSRF-Token (the session's token,
// from the tgld_csrf cookie the login set), and a 401 from an admin route sends the browser to the login.
// One place for every page: the pages' own scripts keep calling fetch as before.
(() => {
  "use strict";
  const CSRF_COOKIE = "tgld_csrf";
  const CSRF_HEADER = "X-CSRF-Token";

  function csrfToken() {
    for (const part of document.cookie.split(";")) {
      const [k, ...v] = part.trim().split("=");
      if (k === CSRF_COOKIE) return decodeURIComponent(v.join("="));
    }
    return null;
  }

  function sameOrigin(input) {
    const url = new URL(input instanceof Request ? input.url : String(input), location.href);
    return url.origin === location.origin ? url : null;
  }

  const nativeFetch = window.fetch.bind(window);
  window.fetch = async (input, init = {}) => {
    const url = sameOrigin(input);
    if (url === null) return nativeFetch(input, init);
    const headers = new Headers(init.headers || (input instanceof Request ? input.headers : undefined));
    const token = csrfToken();
    if (token && !headers.has(CSRF_HEADER)) headers.set(CSRF_HEADER, token);
    const r = await nativeFetch(input, { ...init, headers, credentials: "same-origin" });
    if (r.status === 401 && (url.pathname.startsWith("/api/admin") || url.pathname.startsWith("/api/auth/session"))) {
      location.assign(`/login?next=${encodeURIComponent(location.pathname + location.search)}`);
    }
    return r;
  };

  async function logout() {
    const r = await window.fetch("/api/auth/logout", { method: "POST" });
    if (!r.ok && r.status !== 401) {
      alert(`Could not log out (HTTP ${r.status})`);
      return;
    }
    location.assign("/login");
  }

  function addLogoutButton() {
    const slot = document.querySelector("header") || document.body;
    const b = document.createElement("button");
    b.type = "button";
    b.id = "logout-btn";
    b.textContent = "Log out";
    b.addEventListener("click", logout);
    slot.appendChild(b);
  }

  // A readable message from an error body: the detail text, or each validation error as "field: message"
  // (never the raw validation JSON).
  function readable(body, status) {
    const detail = body && body.detail;
    if (typeof detail === "string") return detail;
    if (Array.isArray(detail)) {
      return detail.map((e) => `${(e.loc || []).filter((x) => x !== "body").join(".") || "request"}: ${e.msg}`)
        .join("; ");
    }
    return `the server answered ${status}`;
  }

  // A same-origin call: the JSON (or text) body, or an Error with the readable message of a refusal.
  async function call(path, options) {
    const r = await window.fetch(path, { cache: "no-store", credentials: "same-origin", ...options });
    const body = r.headers.get("content-type")?.includes("json") ? await r.json() : await r.text();
    if (!r.ok) throw new Error(readable(body, r.status));
    return body;
  }

  function cell(row, text, cls) {
    const td = document.createElement("td");
    td.textContent = text ?? "";
    if (cls) td.className = cls;
    row.appendChild(td);
    return td;
  }

  window.tgldAuth = { csrfToken, logout };
  window.tgldPage = { call, readable, cell };
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", addLogoutButton);
  else addLogoutButton();
})();
