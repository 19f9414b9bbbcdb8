// The dashboard: a hash router over four pages, each refreshed every few seconds while the tab
// is visible (a hidden tab costs the server nothing).
import { ApiError, AuthError, get, token } from "./api.js";
import { h } from "./util.js";
import * as studies from "./pages/studies.js";
import * as study from "./pages/study.js";
import * as trial from "./pages/trial.js";
import * as workers from "./pages/workers.js";

// ?poll_ms= makes tests quick; never faster than 5 refreshes a second.
const POLL_MS = Math.max(200, Number(new URLSearchParams(location.search).get("poll_ms")) || 5000);
const ROUTES = [
  [/^#?\/?$/, studies],
  [/^#\/studies\/?$/, studies],
  [/^#\/studies\/(\d+)$/, study],
  [/^#\/trials\/(\d+)$/, trial],
  [/^#\/workers$/, workers],
];

const main = document.getElementById("main");
const banner = document.getElementById("banner");
const live = document.getElementById("live");
let current = null; // { page, state }
let timer = null;

function route() {
  for (const [re, page] of ROUTES) {
    const m = re.exec(location.hash);
    if (m) return { page, args: m.slice(1) };
  }
  return { page: studies, args: [] };
}

function showBanner(text) {
  banner.textContent = text || "";
  banner.hidden = !text;
}

const forget = document.getElementById("forget");

async function refresh() {
  const c = current; // a refresh still running when the page changes must not block the next
  if (!c || c.busy) return;
  c.busy = true;
  forget.hidden = !token.get();
  try {
    await c.page.refresh(c.state);
    if (c !== current) return;
    showBanner("");
    live.textContent = `updated ${new Date().toLocaleTimeString()}`;
    live.className = "live ok";
  } catch (err) {
    if (c !== current) return;
    if (err instanceof AuthError) {
      askToken(token.get() ? "The stored token was refused; type it again." : "");
    } else {
      showBanner(err instanceof ApiError ? err.message : `error: ${err.message}`);
      live.textContent = "not updating";
      live.className = "live stale";
      if (!(err instanceof ApiError)) console.error(err);
    }
  } finally {
    c.busy = false;
  }
}

async function open() {
  stop();
  if (current && current.page.unmount) current.page.unmount(current.state);
  const { page, args } = route();
  main.replaceChildren();
  document.title = `${page.NAV} · autorl`;
  for (const a of document.querySelectorAll("nav a[data-nav]")) {
    a.classList.toggle("active", a.dataset.nav === page.NAV);
  }
  current = { page, state: page.mount(main, ...args), busy: false };
  await refresh();
  timer = setInterval(() => document.hidden || refresh(), POLL_MS);
}

function stop() {
  if (timer) clearInterval(timer);
  timer = null;
}

// The token form. The token is checked against /status before it is kept; the form is a real
// <form> whose submission never leaves the page (no URL, no server log carries the token).
function askToken(message) {
  stop();
  current = null;
  token.clear();
  forget.hidden = true;
  live.textContent = "sign-in needed";
  live.className = "live stale";
  const input = h("input", {
    type: "password", id: "token", name: "token", autocomplete: "current-password",
    required: true, placeholder: "AUTORL_TOKEN",
  });
  const error = h("p", { class: "error", id: "token-error", role: "alert" }, message);
  const form = h("form", { class: "card token-form", id: "token-form" },
    h("h2", {}, "This server needs a token"),
    h("p", {}, "Type the server's bearer token (AUTORL_TOKEN). It is kept for this tab only."),
    h("label", { for: "token" }, "Token"), input,
    h("button", { type: "submit" }, "Sign in"), error);
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    token.set(input.value.trim());
    try {
      await get("/status");
    } catch (err) {
      token.clear();
      error.textContent = err instanceof AuthError
        ? "Wrong token: the server refused it. Check AUTORL_TOKEN on the server and try again."
        : err.message;
      input.select();
      return;
    }
    open();
  });
  main.replaceChildren(form);
  input.focus();
}

forget.addEventListener("click", (ev) => {
  ev.preventDefault();
  token.clear();
  open();
});
window.addEventListener("hashchange", open);
document.addEventListener("visibilitychange", () => document.hidden || refresh());
open();
