// Shared by the admin pages (load it before the page's own script): the CSRF token and the logout button.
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

  window.tgldAuth = { csrfToken, logout };
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", addLogoutButton);
  else addLogoutButton();
})();
