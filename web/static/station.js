// Shared by every page: API calls with the CSRF header, errors shown plainly, the e-stop, the status bar.
"use strict";

const station = (() => {
  function csrf() {
    const m = document.cookie.match(/(?:^|;\s*)station_csrf=([^;]+)/);
    return m ? decodeURIComponent(m[1]) : "";
  }

  function showError(message) {
    const box = document.getElementById("errors");
    if (!box) { alert(message); return; }
    const line = document.createElement("div");
    line.className = "error";
    line.textContent = message;
    const close = document.createElement("button");
    close.textContent = "×";
    close.className = "quiet";
    close.setAttribute("aria-label", "dismiss");
    close.onclick = () => line.remove();
    line.appendChild(close);
    box.appendChild(line);
    while (box.children.length > 4) box.firstChild.remove();
  }

  function clearErrors() {
    const box = document.getElementById("errors");
    if (box) box.replaceChildren();
  }

  // fetch JSON from the station; an API error is shown (its detail) and thrown, never swallowed
  async function api(method, path, body, { quiet = false, headers = {} } = {}) {
    const init = { method, headers: { "Accept": "application/json", ...headers }, credentials: "same-origin" };
    if (method !== "GET") init.headers["x-csrftoken"] = csrf();
    if (body !== undefined) {
      init.headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
    let response;
    try {
      response = await fetch(path, init);
    } catch (err) {
      const e = new Error(`the station did not answer (${method} ${path}): ${err.message}`);
      e.network = true;
      if (!quiet) showError(e.message);
      throw e;
    }
    const text = await response.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch { data = text; }
    if (!response.ok) {
      if (response.status === 401 && typeof SUBJECT !== "undefined" && SUBJECT.kiosk) {
        // a subject's monitor on a screen pass the experimenter ended: no sign-in form for the subject
        document.body.replaceChildren(el("main", { class: "ended", testid: "screen-ended" },
          el("h1", {}, "This screen was ended by the experimenter."), el("p", {}, "Please wait for the experimenter.")));
      } else if (response.status === 401) { location.href = "/login?next=" + encodeURIComponent(location.pathname + location.search); }
      let detail = data && data.detail !== undefined ? data.detail : text;
      if (Array.isArray(detail)) detail = detail.map(d => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ");
      if (data && data.problems) detail += " — " + data.problems.map(p => `${p.item}: ${p.message}`).join("; ");
      const e = new Error(`${method} ${path} → ${response.status}: ${detail}`);
      e.status = response.status;
      e.detail = detail;
      if (!quiet) showError(e.message);
      throw e;
    }
    return data;
  }

  function el(tag, attrs = {}, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (v === null || v === undefined || v === false) continue;
      if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
      else if (k === "text") node.textContent = v;
      else if (k === "testid") node.dataset.testid = v;
      else node.setAttribute(k, v === true ? "" : v);
    }
    for (const c of children.flat()) if (c !== null && c !== undefined) node.append(c);
    return node;
  }

  function wsUrl(path) {
    return (location.protocol === "https:" ? "wss://" : "ws://") + location.host + path;
  }

  // a websocket that comes back after a drop; onmessage gets parsed JSON
  function live(path, onmessage, onstate) {
    let ws, timer;
    function open() {
      ws = new WebSocket(wsUrl(path));
      ws.onmessage = ev => onmessage(JSON.parse(ev.data));
      ws.onopen = () => onstate && onstate(true);
      ws.onclose = () => { onstate && onstate(false); clearTimeout(timer); timer = setTimeout(open, 1000); };
    }
    open();
    return { close() { clearTimeout(timer); ws.onclose = null; ws.close(); } };
  }

  // every page with an e-stop: the button, Escape as its shortcut, and the release
  function wireEstop() {
    const stop = document.querySelector("[data-testid=estop]");
    if (!stop) return;
    const press = async () => {
      try { await api("POST", "/api/teleop/estop"); document.body.classList.add("estopped"); }
      catch (e) { /* shown */ }
    };
    stop.addEventListener("click", press);
    document.addEventListener("keydown", ev => {
      if (ev.key === "Escape") { ev.preventDefault(); press(); }
    });
    const reset = document.querySelector("[data-testid=estop-reset]");
    if (reset) reset.addEventListener("click", async () => {
      try { await api("POST", "/api/teleop/estop/reset"); } catch (e) { /* shown */ }
    });
  }

  // signing out is a POST with the CSRF header, like every other change
  function wireLogout() {
    const out = document.querySelector("[data-logout]");
    if (out) out.addEventListener("click", async () => {
      await fetch("/logout", { method: "POST", headers: { "x-csrftoken": csrf() }, credentials: "same-origin" });
      location.href = "/login";
    });
  }

  function fmt(v, digits = 1) {
    return v === null || v === undefined || Number.isNaN(v) ? "–" : Number(v).toFixed(digits);
  }

  function countdown(node, seconds, { label = "", onend } = {}) {
    const end = performance.now() + seconds * 1000;
    let raf;
    function tick() {
      const left = Math.max(0, (end - performance.now()) / 1000);
      node.textContent = (label ? label + " " : "") + left.toFixed(1) + " s";
      if (left <= 0) { onend && onend(); return; }
      raf = requestAnimationFrame(tick);
    }
    tick();
    return { cancel() { cancelAnimationFrame(raf); } };
  }

  // A capture's countdown (A3.3): a rest recording, or get ready then push and hold, from its next action.
  // The console counts these steps down from its start; the subject screen counts the same steps from the
  // capture's started_at on the station's clock (GET /api/subjects/{id}/running).
  const READY_S = 1;
  function captureSteps(a) {
    return a.direction === "rest" ? [{ phase: "rest", seconds: a.duration_s || 5 }]
      : [{ phase: "ready", seconds: READY_S }, { phase: "hold", seconds: a.hold_s || 1 }];
  }

  // Where a countdown of steps stands `elapsed` seconds after its start: the step and its seconds left.
  function stepAt(steps, elapsed) {
    let t = elapsed;
    for (const s of steps) {
      if (t < s.seconds) return { phase: s.phase, left: s.seconds - t };
      t -= s.seconds;
    }
    return { phase: "ended", left: 0 };
  }

  // the A3.6 questionnaire as a form, from the definition's items (the console and the subject screen)
  function questionnaireForm(q, onsubmit, { submitText = "Submit the answers" } = {}) {
    const form = el("form", { class: "questionnaire", testid: "questionnaire" });
    for (const item of q.items) {
      const opts = el("div", { class: "opts" }, ...item.scale.map(o => el("label", {},
        el("input", { type: "radio", name: item.id, value: String(o.value) }), o.label)));
      const box = el("fieldset", { class: "q-item" }, el("legend", {}, `${item.id}. ${item.text}`), opts);
      if (item.free_text) box.append(el("label", {}, item.free_text.prompt,
        el("textarea", { name: item.free_text.key, rows: 2, maxlength: item.free_text.max_length })));
      form.append(box);
    }
    form.append(el("button", { type: "submit", class: "primary big", testid: "primary-action" }, submitText));
    form.addEventListener("submit", async ev => {
      ev.preventDefault();
      const answers = {};
      for (const item of q.items) {
        const v = form.querySelector(`input[name="${item.id}"]:checked`)?.value;
        if (v !== undefined) answers[item.id] = /^\d+$/.test(v) ? Number(v) : v;
        if (item.free_text) {
          const t = form.querySelector(`[name="${item.free_text.key}"]`).value.trim();
          if (t) answers[item.free_text.key] = t;
        }
      }
      const missing = q.items.filter(i => answers[i.id] === undefined).map(i => i.id);
      if (missing.length) { showError(`Please answer ${missing.join(", ")}.`); return; }
      try { await onsubmit(answers); } catch (e) { /* shown by api() */ }
    });
    return form;
  }

  // htmx requests carry the CSRF header too
  document.addEventListener("htmx:configRequest", ev => { ev.detail.headers["x-csrftoken"] = csrf(); });
  document.addEventListener("htmx:responseError", ev => {
    showError(`${ev.detail.requestConfig.verb.toUpperCase()} ${ev.detail.requestConfig.path} → ${ev.detail.xhr.status}: ${ev.detail.xhr.responseText.slice(0, 300)}`);
  });
  // a polled region (the trial list, every 4 s) is swapped only when its content changed: a button under
  // the pointer is not replaced by its own copy mid-click
  const lastSwap = new WeakMap();
  document.addEventListener("htmx:beforeSwap", ev => {
    const target = ev.detail.target, body = ev.detail.serverResponse;
    if (!ev.detail.isError && lastSwap.get(target) === body) ev.detail.shouldSwap = false;
    else lastSwap.set(target, body);
  });
  // what the station says is wrong (health "degraded": the database takes no writes, the disk nearly
  // full), on every page of a role that reads health, under the top bar; polled every 5 s
  function wireHealth() {
    const box = document.querySelector("[data-testid=health-alert]");
    if (!box) return;
    const poll = async () => {
      try {
        const h = await api("GET", "/api/health", undefined, { quiet: true });
        box.hidden = h.status === "ok";
        box.textContent = h.status === "ok" ? "" : `Station ${h.status}: ${(h.reasons || []).join("; ")}`;
      } catch (e) { /* the next poll tells */ }
    };
    poll(); setInterval(poll, 5000);
  }

  document.addEventListener("DOMContentLoaded", () => { wireEstop(); wireLogout(); wireHealth(); });

  return { api, csrf, el, live, wsUrl, showError, clearErrors, fmt, countdown, questionnaireForm, captureSteps,
    stepAt };
})();
