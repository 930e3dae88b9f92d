// The rating page. Plain JS, no build step, no libraries.
//
// A rating is held on the page for HOLD_MS (Undo takes it back), then moved
// to the outbox, which is kept in localStorage and sent in order; a send that
// fails for want of the server is retried, so a restart of the rater process
// (or a reload of this page) loses nothing. Each outbox item names the person
// who made it and is sent only while they are signed in: someone else signing
// in on the same browser neither sends nor sees it. The page shows no ids and
// no numbers beyond counts.
"use strict";

const HOLD_MS = 3000;
const RETRY_MS = 2000;
const EMPTY_POLL_MS = 5000;
const OUTBOX_KEY = "mlrl-rater-outbox";
const SPEED_KEY = "mlrl-rater-speed";

const $ = (id) => document.getElementById(id);

const state = {
  csrf: null,
  name: null,      // who is signed in
  current: null,   // the clip on screen, as /api/next gave it
  pending: null,   // {kind: "rate", segment, class, label, clip, timer}
  outbox: loadOutbox(),
  flushing: false,
  lastWaiting: null,
  nextTimer: null,
  videoTimer: null,
  sent: 0,
};

function loadOutbox() {
  try {
    const v = JSON.parse(localStorage.getItem(OUTBOX_KEY) || "[]");
    return Array.isArray(v) ? v : [];
  } catch (_) {
    return [];
  }
}

function saveOutbox() {
  try {
    localStorage.setItem(OUTBOX_KEY, JSON.stringify(state.outbox));
  } catch (_) { /* private mode: the outbox lives in memory only */ }
  document.body.dataset.outbox = String(mine().length);
}

// The outbox items of the person signed in.
function mine() {
  return state.outbox.filter((i) => state.name !== null && i.rater === state.name);
}

// --- talking to the server ------------------------------------------------

async function api(method, path, body) {
  const opts = { method, credentials: "same-origin", cache: "no-store", headers: {} };
  if (body !== undefined) {
    opts.headers["Content-Type"] = "application/json";
    if (state.csrf) opts.headers["X-CSRF-Token"] = state.csrf;
    opts.body = JSON.stringify(body);
  }
  const res = await fetch(path, opts);  // throws if the server is unreachable
  let data = null;
  try { data = await res.json(); } catch (_) { /* not JSON */ }
  return { status: res.status, data: data || {} };
}

function setStatus(text, kind) {
  const el = $("status");
  el.textContent = text || "";
  el.className = "status" + (kind ? " " + kind : "");
  document.body.dataset.offline = kind === "offline" ? "1" : "0";
}

const offline = () =>
  setStatus("Can't reach the rating server right now. Your ratings are kept " +
    "on this page and will be sent as soon as it is back.", "offline");

// --- views ----------------------------------------------------------------

function show(view) {
  for (const id of ["loading", "signin", "rate", "empty"]) $(id).hidden = id !== view;
}

function showSignin(inviteRequired, message) {
  state.current = null;
  state.name = null;
  state.csrf = null;
  saveOutbox();
  $("who").hidden = true;
  $("invite-row").hidden = !inviteRequired;
  $("signin-error").textContent = message || "";
  show("signin");
  $("name").focus();
}

function signedIn(name, csrf, code) {
  state.csrf = csrf;
  state.name = name;
  saveOutbox();
  $("who-name").textContent = name;
  if (code) {
    $("code-value").textContent = code;
    $("code-name").textContent = name;
    $("code-note").hidden = false;
  }
  $("who").hidden = false;
  flush();
  loadNext();
}

async function init() {
  saveOutbox();
  applySpeed(Number(localStorage.getItem(SPEED_KEY)) || 0.5); // half speed: a clip lasts 0.5 to 2.5 s at 1×
  try {
    const { status, data } = await api("GET", "/api/session");
    if (status !== 200) throw new Error("session " + status);
    if (data.signed_in) signedIn(data.name, data.csrf);
    else showSignin(data.invite_required);
  } catch (_) {
    offline();
    setTimeout(init, RETRY_MS);
  }
}

async function onSignin(ev) {
  ev.preventDefault();
  const name = $("name").value.trim();
  if (!name) {
    $("signin-error").textContent = "Please type your name.";
    return;
  }
  const body = { name };
  if (!$("invite-row").hidden) body.invite = $("invite").value.trim();
  const code = $("code").value.trim();
  if (code) body.code = code;
  try {
    const { status, data } = await api("POST", "/api/signin", body);
    if (status === 200) {
      $("code").value = "";
      signedIn(data.name, data.csrf, data.code);
    } else {
      $("signin-error").textContent = data.error || "Signing in did not work. Please try again.";
      if (status === 403 && !code && !/invite/.test(data.error || "")) $("code").focus();
    }
  } catch (_) {
    $("signin-error").textContent = "Can't reach the rating server. Please try again in a moment.";
  }
}

async function onSignout() {
  // A held rating goes to the outbox under this person, for their next sign-in.
  if (state.pending) commit();
  try { await api("POST", "/api/signout", {}); } catch (_) { /* signed out locally anyway */ }
  state.csrf = null;
  state.name = null;
  $("code-note").hidden = true;
  stopVideo();
  init();
}

// --- the next clip --------------------------------------------------------

function unsentIds() {
  const ids = mine().map((i) => i.segment);
  if (state.pending) ids.push(state.pending.segment);
  return ids;
}

async function loadNext() {
  clearTimeout(state.nextTimer);
  const exclude = unsentIds().slice(0, 32);
  const q = exclude.length ? "?exclude=" + encodeURIComponent(exclude.join(",")) : "";
  let r;
  try {
    r = await api("GET", "/api/next" + q);
  } catch (_) {
    offline();
    state.nextTimer = setTimeout(loadNext, RETRY_MS);
    return;
  }
  if (r.status === 401) return showSignin(false, "Please sign in again.");
  if (r.status !== 200) {
    setStatus("Something went wrong on the rating server; trying again.", "offline");
    state.nextTimer = setTimeout(loadNext, RETRY_MS);
    return;
  }
  if (!state.flushing && state.outbox.length === 0) setStatus("");
  const d = r.data;
  if (d.state === "segment") {
    showClip(d);
  } else if (d.state === "pending") {
    // The next clip is the one whose rating this page still holds: it stays
    // on screen until that rating is sent (or undone).
  } else {
    state.current = null;
    stopVideo();
    if (!state.pending) show("empty");
    state.nextTimer = setTimeout(loadNext, EMPTY_POLL_MS);
  }
}

function showClip(clip) {
  state.current = clip;
  $("task-title").textContent = clip.title;
  $("task-good").textContent = clip.good;
  buildButtons(clip.labels);
  showWaiting(clip.waiting);
  markChosen(null);
  show("rate");
  startVideo(clip.video);
}

function showWaiting(n) {
  state.lastWaiting = n;
  const left = Math.max(0, n);
  $("waiting").textContent = left === 1 ? "1 clip left to rate, this one included."
    : left + " clips left to rate, this one included.";
}

function buildButtons(labels) {
  const box = $("classes");
  const now = Array.from(box.children).map((b) => b.dataset.label).join("\n");
  if (now === labels.join("\n")) return;
  box.textContent = "";
  box.style.setProperty("--n", String(labels.length));
  labels.forEach((label, i) => {
    const b = document.createElement("button");
    b.type = "button";
    b.className = "class-button";
    b.dataset.cls = String(i);
    b.dataset.label = label;
    b.style.setProperty("--hue", String(Math.round((120 * i) / Math.max(1, labels.length - 1))));
    const text = document.createElement("span");
    text.textContent = label;
    const key = document.createElement("kbd");
    key.textContent = keyFor(i, labels.length);
    b.append(text, key);
    b.addEventListener("click", () => rate(i));
    box.append(b);
  });
}

function keyFor(i, n) {
  return i < 9 ? String(i + 1) : (n === 10 && i === 9 ? "0" : "");
}

function markChosen(cls) {
  for (const b of $("classes").children) {
    const on = cls !== null && Number(b.dataset.cls) === cls;
    b.classList.toggle("chosen", on);
    b.setAttribute("aria-pressed", on ? "true" : "false");
  }
}

// --- video ----------------------------------------------------------------

function stopVideo() {
  clearTimeout(state.videoTimer);
  const v = $("video");
  v.removeAttribute("src");
  v.load();
}

async function startVideo(url) {
  clearTimeout(state.videoTimer);
  const v = $("video");
  const note = $("video-note");
  if (v.dataset.url === url && v.getAttribute("src")) return;
  v.dataset.url = url;
  v.removeAttribute("src");
  note.textContent = "Getting the clip ready…";
  note.hidden = false;
  let status;
  try {
    status = (await fetch(url, { method: "HEAD", credentials: "same-origin", cache: "no-store" })).status;
  } catch (_) {
    status = 0;
  }
  if (!state.current || state.current.video !== url) return; // moved on meanwhile
  if (status === 200) {
    note.hidden = true;
    v.src = url;
    v.defaultPlaybackRate = v.playbackRate = currentSpeed();
    v.play().catch(() => { /* autoplay of a muted video is allowed; ignore */ });
  } else if (status === 500 || status === 404) {
    v.dataset.url = "";
    note.textContent = "This clip can't be shown. Please skip it.";
  } else {
    if (status === 0) offline();
    state.videoTimer = setTimeout(() => { v.dataset.url = ""; startVideo(url); }, 1000);
  }
}

function currentSpeed() {
  const on = document.querySelector(".speed button[aria-pressed='true']");
  return on ? Number(on.dataset.speed) : 1;
}

function applySpeed(speed) {
  let found = false;
  for (const b of document.querySelectorAll(".speed button")) {
    const on = Number(b.dataset.speed) === speed;
    found = found || on;
    b.setAttribute("aria-pressed", on ? "true" : "false");
  }
  if (!found) return applySpeed(1);
  const v = $("video");
  v.defaultPlaybackRate = v.playbackRate = speed;
  try { localStorage.setItem(SPEED_KEY, String(speed)); } catch (_) { /* fine */ }
}

// --- rating, skipping, undo -----------------------------------------------

function rate(cls) {
  const clip = state.current;
  if (!clip || clip.done || cls < 0 || cls >= clip.labels.length || $("rate").hidden) return;
  const p = state.pending;
  if (p && p.segment === clip.segment) {
    // The held rating is for the clip on screen: the same button again sends
    // it now; another changes it.
    if (p.cls === cls) return commit();
    clearTimeout(p.timer);
  } else if (p) {
    commit();
  }
  state.pending = { kind: "rate", segment: clip.segment, cls, label: clip.labels[cls], clip };
  markChosen(cls);
  showPending();
  state.pending.timer = setTimeout(commit, HOLD_MS);
  loadNext();
}

function showPending() {
  const p = state.pending;
  $("pending-text").textContent = "Your rating: \u201c" + p.label + "\u201d. Sending in a moment.";
  $("pending").hidden = false;
  const bar = $("pending-bar");
  bar.classList.remove("run");
  void bar.offsetWidth; // restart the CSS animation
  bar.classList.add("run");
}

function hidePending() {
  $("pending").hidden = true;
  $("pending-bar").classList.remove("run");
}

function commit() {
  const p = state.pending;
  if (!p) return;
  clearTimeout(p.timer);
  state.pending = null;
  hidePending();
  state.outbox.push({ kind: p.kind, segment: p.segment, class: p.cls, rater: state.name });
  saveOutbox();
  if (state.current && state.current.segment === p.segment) {
    state.current.done = true;
    $("video-note").textContent = "Thank you! Loading the next clip…";
    $("video-note").hidden = false;
  }
  flush();
}

function skip() {
  const clip = state.current;
  if (!clip || clip.done || $("rate").hidden) return;
  const p = state.pending;
  if (p && p.segment === clip.segment) {
    clearTimeout(p.timer);
    state.pending = null;
    hidePending();
  } else if (p) {
    commit();
  }
  state.outbox.push({ kind: "skip", segment: clip.segment, rater: state.name });
  saveOutbox();
  state.current = null;
  stopVideo();
  flush();
  loadNext();
}

function undo() {
  const p = state.pending;
  if (!p) return;
  clearTimeout(p.timer);
  state.pending = null;
  hidePending();
  if (!state.current || state.current.segment !== p.segment) showClip(p.clip);
  markChosen(null);
  setStatus("Undone. Rate this clip again.");
}

// --- sending --------------------------------------------------------------

async function flush() {
  if (state.flushing || !state.csrf) return;
  state.flushing = true;
  let sentAny = false;
  while (mine().length > 0) {
    const item = mine()[0];
    const who = state.name;
    const path = item.kind === "skip" ? "/api/skip" : "/api/rate";
    const body = item.kind === "skip" ? { segment: item.segment } : { segment: item.segment, class: item.class };
    let r;
    try {
      r = await api("POST", path, body);
    } catch (_) {
      r = null;
    }
    if (r && r.status === 403 && await refreshCsrf()) continue;
    if (r && r.status === 401) {
      state.flushing = false;
      return showSignin(false, "Please sign in again; your ratings are kept and will be sent.");
    }
    if (!r || r.status >= 500 || r.status === 421 || r.status === 403) {
      offline();
      state.flushing = false;
      setTimeout(flush, RETRY_MS);
      return;
    }
    if (state.name !== who) break; // signed out meanwhile: the item stays
    state.outbox.splice(state.outbox.indexOf(item), 1);
    saveOutbox();
    sentAny = true;
    if (r.status === 200) {
      state.sent += 1;
      document.body.dataset.sent = String(state.sent);
      setStatus("");
    } else {
      // 4xx: this one cannot be taken (the clip got all its ratings from
      // others meanwhile, or is gone); nothing to retry.
      setStatus("That clip no longer needed a rating; thank you anyway.");
    }
  }
  state.flushing = false;
  // The clip on screen was rated (and its rating is now sent), or there is
  // none: on to the next.
  if (sentAny && (!state.current || state.current.done)) loadNext();
}

async function refreshCsrf() {
  try {
    const { status, data } = await api("GET", "/api/session");
    if (status === 200 && data.signed_in && data.csrf !== state.csrf) {
      state.csrf = data.csrf;
      return true;
    }
  } catch (_) { /* offline: the caller retries */ }
  return false;
}

// --- keys -----------------------------------------------------------------

function onKey(ev) {
  const t = ev.target;
  if (t && (t.tagName === "INPUT" || t.tagName === "TEXTAREA")) return;
  if ((ev.ctrlKey || ev.metaKey) && ev.key.toLowerCase() === "z") {
    ev.preventDefault();
    return undo();
  }
  if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
  const n = state.current ? state.current.labels.length : 0;
  const k = ev.key;
  if (k >= "1" && k <= "9") rate(Number(k) - 1);
  else if (k === "0") (n === 10 ? rate(9) : skip());
  else if (k === "s" || k === "S") skip();
  else if (k === "u" || k === "U") undo();
  else if (k === "Enter" && state.pending) commit();
  else return;
  ev.preventDefault();
}

document.addEventListener("DOMContentLoaded", () => {
  $("signin-form").addEventListener("submit", onSignin);
  $("signout").addEventListener("click", onSignout);
  $("skip").addEventListener("click", skip);
  $("undo").addEventListener("click", undo);
  $("code-ok").addEventListener("click", () => { $("code-note").hidden = true; });
  for (const b of document.querySelectorAll(".speed button")) {
    b.addEventListener("click", () => applySpeed(Number(b.dataset.speed)));
  }
  document.addEventListener("keydown", onKey);
  init();
});
