// The experimenter's console for one subject: next-action drives the protocol card; live state, plot, trials.
"use strict";
(() => {
  const { api, el, fmt, countdown, showError } = station;
  const SID = CONSOLE.subject_id;
  const $ = id => document.getElementById(id);
  const WORDS = { L: "left", R: "right", F: "forward", B: "backward", TU: "toe up", TD: "toe down", S: "supination",
    P: "pronation", rest: "rest" };
  let busy = false;          // a step is under way here (countdown, capture): next-action must not replace it
  let current = null;        // the action on the card
  let lastKey = "";
  let asked = 0, shown = 0;  // next-action requests sent / the newest one whose answer was used
  let snapshot = {};

  // ---------------------------------------------------------------- the protocol card
  function param(label, value) { return value === null || value === undefined ? null : el("span", {}, `${label}: ${value}`); }

  function button(text, onclick, { primary = false, testid = null, cls = "" } = {}) {
    return el("button", { type: "button", class: `${primary ? "primary big" : ""} ${cls}`.trim(),
      testid: primary && !testid ? "primary-action" : testid,
      onclick: async ev => {
        const b = ev.currentTarget;
        if (b.disabled) return;
        b.disabled = true;
        try { await onclick(); } catch (e) { /* shown by api() */ } finally { b.disabled = false; }
      } }, text);
  }

  function setControls(...nodes) { $("pa-controls").replaceChildren(...nodes.filter(Boolean)); }

  function actionKey(a) { return JSON.stringify([a.kind, a.day, a.step, a.direction, a.rep, a.round, a.trial_index, a.task, a.interface, a.phase, a.started_at, a.not_before]); }

  async function refresh(force = false) {
    let next;
    const n = ++asked;
    try { next = await api("GET", `/api/subjects/${SID}/next-action`, undefined, { quiet: !force }); }
    catch (e) { return; }
    // answers can come back out of order on a loaded machine: one asked before a step was taken must not
    // put the step's card back (and a half-filled questionnaire with it)
    if (n < shown) return;
    shown = n;
    const a = next.action;
    renderProgress(next.progress);
    const key = actionKey(a);
    if (busy || (!force && key === lastKey)) return;
    lastKey = key;
    current = a;
    render(a);
  }

  function renderProgress(p) {
    const box = $("pa-progress");
    box.replaceChildren();
    for (const line of p.lines || []) {
      const cur = !line.complete && !box.querySelector(".cur");
      box.append(el("span", { class: cur ? "cur" : "" }, `day ${line.day} · ${line.label}`),
        el("span", { class: "bar" }, el("i", { style: `width:${Math.min(100, 100 * line.done / Math.max(1, line.required))}%` })),
        el("span", { class: cur ? "cur" : "" }, `${line.done}/${line.required}`));
    }
  }

  function render(a) {
    const label = { wait_trial_running: "trial running", part_rest: "rest before the next part" }[a.kind] || a.kind.replaceAll("_", " ");
    $("pa-head").textContent = a.kind === "done" ? "Protocol complete" : `Day ${a.day ?? "–"} · ${label}${a.part ? " · " + a.part : ""}`;
    $("pa-instruction").textContent = a.instruction;
    $("pa-params").replaceChildren(...[
      param("interface", a.interface), param("task", a.task), param("phase", a.phase !== a.kind ? a.phase : null),
      param("direction", a.direction ? `${a.direction} (${WORDS[a.direction] || a.direction})` : null),
      param("repetition", a.rep && a.repetitions ? `${a.rep}/${a.repetitions}` : a.rep),
      param("round", a.round && a.rounds ? `${a.round}/${a.rounds}` : null), param("hold", a.hold_s ? `${a.hold_s} s` : null),
      param("trial", a.trial_index), param("arrangement", a.arrangement), param("wire path", a.wire_path),
      param("start plate", a.start_plate), param("foot", a.foot), param("time limit", a.time_limit_s ? `${a.time_limit_s} s` : null),
      param("successes", a.successes_required ? `${a.successes ?? 0}/${a.successes_required}` : null),
      param("progress", a.progress),
    ].filter(Boolean));
    $("pa-countdown").hidden = true;
    $("pa-extra").replaceChildren();
    const handler = HANDLERS[a.kind];
    if (handler) handler(a); else setControls();
  }

  async function step(fn) {
    busy = true;
    try { await fn(); } finally { busy = false; }
    document.body.dispatchEvent(new Event("trials-changed"));
    await refresh(true);
  }

  function wait(seconds, label, phase) {
    const node = $("pa-countdown");
    node.hidden = false;
    node.dataset.phase = phase;
    node.classList.toggle("hold", phase === "hold");
    return new Promise(resolve => countdown(node, seconds, { label, onend: resolve }));
  }

  const post = (path, body) => api("POST", path, body ?? {});

  async function openSession() {
    const sessions = await api("GET", `/api/subjects/${SID}/sessions`);
    return sessions.filter(s => !s.ended_at).slice(-1)[0] || sessions.slice(-1)[0];
  }

  async function runningTrial() {
    const trials = await api("GET", `/api/subjects/${SID}/trials`);
    return trials.find(t => t.status === "running");
  }

  const HANDLERS = {
    start_day: a => setControls(button(`Open day ${a.day}${a.part ? " (" + a.part + ")" : ""}`, () =>
      step(() => post(`/api/subjects/${SID}/sessions`, { day: a.day, phase: a.part || "" })), { primary: true })),

    part_rest: a => {
      setControls(button("Check again", () => refresh(true)));
      if (a.not_before) {
        const left = (new Date(a.not_before) - Date.now()) / 1000;
        if (left > 0) wait(left, "rest until the next part:", "rest").then(() => refresh(true));
      }
    },

    end_of_day: a => setControls(button(`Close day ${a.day}`, () => step(async () => {
      const s = await openSession();
      await post(`/api/sessions/${s.id}/end`);
    }), { primary: true })),

    dominant_leg: a => {
      const path = `/api/subjects/${SID}/dominant-leg`;
      if (a.step === "kick") {
        setControls(el("span", {}, "The subject kicked with the"),
          button("left leg", () => step(() => post(path + "/kicks", { leg: "left" })), { testid: "kick-left" }),
          button("right leg", () => step(() => post(path + "/kicks", { leg: "right" })), { testid: "kick-right" }));
      } else if (a.step === "self_report") {
        setControls(el("span", {}, "The subject says their dominant leg is"),
          button("left", () => step(() => api("PUT", path, { self_report: "left" })), { testid: "self-left" }),
          button("right", () => step(() => api("PUT", path, { self_report: "right" })), { testid: "self-right" }));
      } else {
        const select = el("select", { testid: "backup-test" }, ...(a.backup_tests || ["step_forward", "one_leg_balance"])
          .map(t => el("option", { value: t }, t.replaceAll("_", " "))));
        const put = leg => step(() => api("PUT", path, { backup_test: select.value, backup_result: leg }));
        setControls(el("label", {}, "Backup test ", select), el("span", {}, "result:"),
          button("left", () => put("left"), { testid: "backup-left" }), button("right", () => put("right"), { testid: "backup-right" }));
      }
    },

    capture: a => {
      const start = () => step(async () => {
        const cap = await post(`/api/subjects/${SID}/captures`, { interface: a.interface, direction: a.direction, repetition: a.rep });
        setControls(el("span", { class: "hint" }, `capture ${cap.id} recording…`));
        const labels = { rest: "Rest, foot relaxed:", ready: "Get ready:", hold: `Push ${WORDS[a.direction] || a.direction} and hold:` };
        for (const s of station.captureSteps(a)) await wait(s.seconds, labels[s.phase], s.phase);
        $("pa-countdown").dataset.phase = "ended";
        $("pa-countdown").textContent = "Done: keep it or discard it";
        await new Promise(resolve => setControls(
          button("Keep the capture", async () => { await post(`/api/captures/${cap.id}/finish`, { status: "completed" }); resolve(); }, { primary: true }),
          button("Discard and redo", async () => { await post(`/api/captures/${cap.id}/finish`, { status: "discarded" }); resolve(); }, { testid: "discard-capture" })));
      });
      setControls(button(a.direction === "rest" ? "Start the rest capture" : `Start capture: ${WORDS[a.direction] || a.direction}`, start, { primary: true }),
        a.optional ? button("Skip the diagonals", () => step(() => post(`/api/subjects/${SID}/diagonals/skip`,
          { reason: prompt("Why are the diagonals skipped?", "not needed for this subject") || "skipped by the experimenter" })),
          { testid: "skip-diagonals" }) : null);
    },

    button_round: a => setControls(button(`Start button round ${a.round}`, () => step(async () => {
      const cap = await post(`/api/subjects/${SID}/captures`, { interface: "buttons", direction: "round", repetition: a.round });
      await new Promise(resolve => setControls(el("span", {}, `Round ${a.round}: the subject presses ${(a.buttons || []).join(", ")}.`),
        button("Round done", async () => { await post(`/api/captures/${cap.id}/finish`, {}); resolve(); }, { primary: true })));
    }), { primary: true })),

    fit_mapping: a => setControls(button(`Fit the mapping (${a.method})`, () => step(async () => {
      const fit = await post(`/api/subjects/${SID}/mapping/fit`, { method: a.method });
      showFit(fit);
      loadZeroBands();
    }), { primary: true })),

    practice: a => setControls(button(`Start practice (${a.duration_s ?? "–"} s)`, () => step(async () => {
      const trial = await post(`/api/subjects/${SID}/trials`, { task: a.task, interface: a.interface, phase: "practice" });
      await post(`/api/trials/${trial.id}/run`, { wire_path: a.wire_path, start_plate: a.start_plate || "a" });
      await wait(a.duration_s || 60, "Practice:", "practice");
      const now = await api("GET", `/api/trials/${trial.id}`);
      if (now.status === "running") await post(`/api/trials/${trial.id}/finish`, { outcome: "completed" });
    }), { primary: true })),

    trial: a => setControls(button(`Start trial ${a.trial_index} on the loop`, () => step(async () => {
      const trial = await post(`/api/subjects/${SID}/trials`, { task: a.task, interface: a.interface, phase: a.phase });
      await post(`/api/trials/${trial.id}/run`, { wire_path: a.wire_path, start_plate: a.start_plate || "a" });
    }), { primary: true })),

    wait_trial_running: a => {
      const interrupt = button("Interrupt the trial…", async () => {
        const reason = prompt("Why is the trial interrupted? (kept with the record)");
        if (!reason) return;
        const t = await runningTrial();
        if (t) await step(() => post(`/api/trials/${t.id}/interrupt`, { reason }));
      }, { testid: "interrupt-trial", cls: "danger" });
      const runIt = !snapshot.run ? button("Run it on the loop", async () => {
        const t = await runningTrial();
        if (t) await step(() => post(`/api/trials/${t.id}/run`, { wire_path: current.wire_path, start_plate: current.start_plate || "a" }));
      }) : null;
      const finishPractice = a.phase === "practice" ? button("End the practice", async () => {
        const t = await runningTrial();
        if (t) await step(() => post(`/api/trials/${t.id}/finish`, { outcome: "completed" }));
      }, { primary: true }) : null;
      // when the scoring cannot end it (a stuck board, a subject who gives up): the conductor's call, audited
      const finishAs = (outcome, label) => a.phase === "practice" ? null : button(label, async () => {
        const reason = prompt(`Why do you mark the trial ${outcome} by hand? (kept with the record)`);
        if (!reason) return;
        const t = await runningTrial();
        if (t) await step(() => post(`/api/trials/${t.id}/finish`, { outcome, reason }));
      }, { testid: `finish-${outcome}` });
      setControls(finishPractice, runIt, finishAs("completed", "Mark completed…"), finishAs("failed", "Mark failed…"),
        interrupt, el("span", { class: "hint" }, "The task's scoring ends the trial; or finish it (completed / failed) or stop it."));
    },

    break: a => {
      const key = `station-break-${SID}`;
      const end = async id => { await post(`/api/breaks/${id}/end`); localStorage.removeItem(key); };
      const after = Number((a.reason || "").match(/after_(\d+)_successes/)?.[1] || a.successes || 1);
      if (a.started_at && localStorage.getItem(key)) {
        const id = localStorage.getItem(key);
        const left = (a.duration_s || 0) - (Date.now() - new Date(a.started_at)) / 1000;
        setControls(button("End the break", () => step(() => end(id)), { primary: true }));
        if (left > 0) wait(left, "Break:", "break");
        return;
      }
      setControls(button(`Start the break (${a.duration_s} s)`, () => step(async () => {
        const row = await post(`/api/subjects/${SID}/breaks`, { task: a.task, interface: a.interface, phase: a.phase, after_successes: after });
        localStorage.setItem(key, row.id);
        const w = wait(row.duration_s ?? a.duration_s, "Break:", "break");
        await new Promise(resolve => setControls(button("End the break", async () => { await end(row.id); resolve(); }, { primary: true })));
        await Promise.race([w, Promise.resolve()]);
      }), { primary: true }));
    },

    questionnaire: a => {
      const form = station.questionnaireForm(CONSOLE.questionnaire, async answers => {
        await step(() => post(`/api/subjects/${SID}/questionnaires`, { interface: a.interface, answers }));
      });
      setControls(el("span", { class: "hint" }, "The subject may fill it in on the subject screen, or you with them here:"));
      $("pa-extra").replaceChildren(form);
    },

    done: () => setControls(el("span", {}, "Every step of the protocol is recorded. The admin page exports it.")),
  };


  function showFit(fit) {
    const report = CONSOLE.report[fit.method] || {};
    const rows = {};
    for (const r of fit.accuracy) (rows[r.direction] ||= {})[r.evaluation] = r;
    const pct = v => v === null || v === undefined ? "–" : (100 * v).toFixed(0) + " %";
    const table = el("table", { testid: "accuracy-table" },
      el("thead", {}, el("tr", {}, el("th", {}, "direction"), el("th", { class: "num" }, "held out"),
        el("th", { class: "num" }, "diagonal test"), el("th", { class: "num" }, "training"),
        el("th", { class: "num" }, `report, ${CONSOLE.figures[fit.method] || fit.method}`))),
      el("tbody", {}, ...Object.keys(rows).map(d => el("tr", {}, el("td", {}, `${d} ${WORDS[d] ? "(" + WORDS[d] + ")" : ""}`),
        ...["held_out", "diagonal_test", "training"].map(k => el("td", { class: "num" }, rows[d][k] ? pct(rows[d][k].accuracy) : "–")),
        el("td", { class: "num" }, pct(report[d])))),
        el("tr", {}, el("th", {}, "total"), el("th", { class: "num" }, pct(fit.totals.held_out)), el("th", { class: "num" }, pct(fit.totals.diagonal_test)),
          el("th", { class: "num" }, pct(fit.totals.training)), el("th", { class: "num" }, pct(report.total)))));
    const box = el("section", { class: "card", id: "fit-result" }, el("h2", {}, `Mapping ${fit.model_id}: ${fit.method} at ${fit.rate_hz} Hz`), table,
      ...(fit.notes || []).map(n => el("p", { class: "hint" }, n)));
    $("fit-result")?.remove();
    $("trial-list").closest("section").after(box);  // below the live trial and its list: those come first
  }

  // ---------------------------------------------------------------- status bar
  function link(id, l) {
    const node = $(id);
    const dot = node.querySelector(".dot"), text = node.querySelector("span:last-child");
    if (!l) { dot.className = "dot"; text.textContent = "none"; return; }
    const errors = (l.lost || 0) + (l.crc_errors || 0) + (l.decode_errors || 0);
    dot.className = "dot " + (!l.connected ? "bad" : l.stale ? "warn" : "ok");
    text.textContent = l.connected ? `${fmt(l.rate_hz, 0)} Hz · ${errors} errors` : `disconnected${l.last_error ? ": " + l.last_error : ""}`;
  }
  function armLink(a) {
    // the arm's controller over EGM (SPEC §9: a controller silent for 100 ms is a lost arm, and says so here)
    const node = $("st-link-arm");
    const dot = node.querySelector(".dot"), text = node.querySelector("span:last-child");
    if (!a || a.kind !== "egm") { dot.className = "dot ok"; text.textContent = a ? "simulated in the loop" : "…"; return; }
    dot.className = "dot " + (a.connected ? "ok" : "bad");
    text.textContent = a.connected ? `EGM · ${a.answered} answered · ${a.skipped} skipped`
      : a.received ? "lost: no message for 100 ms (a trial is interrupted)" : "waiting for the controller's first message";
  }
  // the data folder's free space: a warning below twice the floor, refused trials below it (STATION_MIN_FREE_MB)
  function disk(d, db) {
    const node = $("st-disk");
    if (!node || !d) return;
    const lost = db && db.lost;  // the database takes no writes: a full disk, or a lost server
    node.querySelector(".dot").className = "dot " + (lost || d.below_floor ? "bad" : d.low ? "warn" : "ok");
    node.querySelector("span:last-child").textContent = lost
      ? `cannot write (${db.loss}): ${d.free_mb} MB free; runs stopped, ${db.kept_samples} samples waiting in memory, ${db.spooled_blocks} blocks in the spool${db.samples_lost ? `, ${db.samples_lost} lost` : ""}`
      : d.below_floor ? `${d.free_mb} MB free: new trials are refused below ${d.floor_mb} MB`
      : d.low ? `${d.free_mb} MB free: low (trials stop starting below ${d.floor_mb} MB)` : `${d.free_mb} MB free`;
  }
  async function status() {
    try {
      const h = await api("GET", "/api/health", undefined, { quiet: true });
      link("st-pedal", h.links.pedal); link("st-buttons", h.links.buttons); link("st-board", h.links.board);
      disk(h.disk, h.database);
      const s = await api("GET", "/api/teleop/state", undefined, { quiet: true });
      armLink((s.snapshot || {}).arm);
      const f = s.figures;
      $("st-loop").querySelector("span").textContent = `${fmt(f.ticks_per_s, 0)} ticks/s · latency p99 ${fmt(f.latency_ms_p99, 1)} ms · missed ${fmt(100 * f.missed_fraction, 1)} %`;
    } catch (e) { /* the next poll tells */ }
  }

  function safety(snap) {
    const s = snap.safety || {};
    const node = $("st-safety").querySelector("span");
    // a stop names its cause: the faults still active, or what stopped it while it waits for neutral input
    const why = (s.reasons || []).join(", ") || (s.latched_by ? `${s.latched_by}; until the input is neutral` : "until the input is neutral");
    node.textContent = s.estop ? "E-STOP pressed" : s.stopped ? `stopped (${why})` : "free";
    node.className = s.stopped ? "safety-stopped" : "";
    document.body.classList.toggle("estopped", !!s.estop);
    const reset = document.querySelector("[data-testid=estop-reset]");
    if (reset) reset.hidden = !s.estop;
    $("estop-hint").textContent = s.estop ? "E-STOP PRESSED: the arm is stopped. Release it when it is safe; it moves again only from neutral input."
      : "Emergency stop: the button or Esc, from anywhere on this page.";
  }

  // ---------------------------------------------------------------- the running trial, live
  function trialLive(snap) {
    const run = snap.run;
    $("tl-clock").textContent = run ? fmt(run.clock_s, 1) : "–";
    $("tl-wrong").textContent = run && run.wrong_hits !== undefined ? run.wrong_hits : "–";
    $("tl-coll").textContent = run && run.collisions !== undefined ? run.collisions : "–";
    const leds = run && run.leds ? run.leds : [];
    $("tl-done").textContent = run && run.done !== undefined ? `${run.done}/${leds.length}` : "–";
    const box = $("tl-leds");
    if (box.children.length !== leds.length) box.replaceChildren(...leds.map(() => el("i")));
    leds.forEach((on, i) => box.children[i].classList.toggle("on", !!on));
  }
  async function eyeChecks() {
    try {
      const o = await api("GET", "/api/observer/trial", undefined, { quiet: true });
      $("tl-eye").textContent = o.running ? `${o.eye_checks_count}${o.looking ? " 👁" : ""}` : "–";
    } catch (e) { /* next poll */ }
  }

  // ---------------------------------------------------------------- the force plot (uPlot), zero bands shaded
  const AXES = [["Fx", "N"], ["Fy", "N"], ["Fz", "N"], ["M", "N·m"]];
  const WINDOW_S = 8;
  let bands = { lo: [-0.5, -0.5, -0.5, -0.02], hi: [0.5, 0.5, 0.5, 0.02], label: "default zero band (no mapping yet)" };
  const series = { t: [], v: [[], [], [], []] };
  const plots = [];
  let dirty = false;
  function makePlots() {
    const box = $("force-plot");
    const width = Math.max(280, box.clientWidth - 4);
    AXES.forEach(([name, unit], i) => {
      const band = {
        hooks: { drawClear: [u => {
          const lo = u.valToPos(bands.lo[i], "y", true), hi = u.valToPos(bands.hi[i], "y", true);
          u.ctx.save(); u.ctx.fillStyle = "rgba(31,95,153,0.16)";
          u.ctx.fillRect(u.bbox.left, hi, u.bbox.width, lo - hi); u.ctx.restore();
        }] },
      };
      plots.push(new uPlot({
        width, height: 92, plugins: [band], legend: { show: false }, cursor: { show: false },
        scales: { x: { time: false }, y: { range: (u, min, max) => {
          const m = Math.max(Math.abs(min), Math.abs(max), Math.abs(bands.lo[i]) * 2, Math.abs(bands.hi[i]) * 2);
          return [-m * 1.1, m * 1.1]; } } },
        axes: [{ show: i === 3, size: 24 }, { size: 54, label: `${name} ${unit}`, labelSize: 14 }],
        series: [{}, { stroke: ["#1f5f99", "#2e7d32", "#a65f00", "#8e24aa"][i], width: 1.5 }],
      }, [[], []], box));
    });
  }
  function pushSignal(snap) {
    if (!snap.signal) return;
    const t = snap.t_ns / 1e9;
    series.t.push(t);
    snap.signal.forEach((v, i) => series.v[i].push(v));
    while (series.t.length && series.t[0] < t - WINDOW_S) { series.t.shift(); series.v.forEach(a => a.shift()); }
    if (!dirty) {  // at most PLOT_HZ redraws a second: an 8 s trace reads the same at 10 as at 30
      dirty = true;
      setTimeout(() => requestAnimationFrame(draw), Math.max(0, lastDraw + 1000 / PLOT_HZ - performance.now()));
    }
  }
  const PLOT_HZ = 10;
  let draws = 0, lastDraw = 0;
  function draw() {
    dirty = false;
    lastDraw = performance.now();
    const t0 = series.t[series.t.length - 1] || 0;
    const xs = series.t.map(t => t - t0);
    plots.forEach((p, i) => p.setData([xs, series.v[i]]));
    $("force-plot").dataset.draws = String(++draws);
  }
  async function loadZeroBands() {
    try {
      const models = await api("GET", `/api/subjects/${SID}/mapping-models`, undefined, { quiet: true });
      const active = models.find(m => m.active);
      if (active) {
        const full = await api("GET", `/api/mapping-models/${active.id}`, undefined, { quiet: true });
        const z = full.model && full.model.zero_regions;
        if (z && z.lo && z.hi) bands = { lo: z.lo, hi: z.hi, label: `the subject's zero bands (model ${active.id}, ${active.method})` };
      }
    } catch (e) { /* keep the default */ }
    $("plot-zero").textContent = "· shaded: " + bands.label;
    plots.forEach(p => p.redraw());
  }

  // ---------------------------------------------------------------- the view: the 3D scene or the plan
  // viser's scene drawn in software WebGL (no GPU) takes most of a core and slows every click on the page;
  // the plan view (planview.js) draws the same arm and board on a 2D canvas for a few per cent. Auto picks
  // the plan when WebGL is software; a choice made here is kept in this browser.
  const VIEW_KEY = "station.viewMode";
  let plan = null;
  function softwareWebGL() {
    try {
      const gl = document.createElement("canvas").getContext("webgl");
      if (!gl) return true;
      const info = gl.getExtension("WEBGL_debug_renderer_info");
      const renderer = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
      const lose = gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();
      return /swiftshader|llvmpipe|softpipe|software|basic render/i.test(renderer);
    } catch (e) { return true; }
  }
  async function showView(choice) {
    const frame = $("view-3d"), canvas = $("view-plan");
    const has3d = !!frame;
    const soft = choice === "auto" && has3d ? softwareWebGL() : false;
    const mode = !has3d ? "plan" : choice === "auto" ? (soft ? "plan" : "3d") : choice;
    document.querySelectorAll("[data-view-mode]").forEach(b => b.setAttribute("aria-pressed", String(b.dataset.viewMode === choice)));
    $("view-why").textContent = !has3d ? "" : choice !== "auto" ? `(${mode === "3d" ? "3D" : "plan"}: your choice in this browser)`
      : soft ? "(auto: this browser draws WebGL in software)" : "(auto: WebGL on the graphics card)";
    if (has3d) {
      frame.hidden = mode !== "3d";
      if (mode === "3d" && frame.getAttribute("src") !== "/view/") frame.src = "/view/";
      if (mode !== "3d" && frame.getAttribute("src")) frame.src = "about:blank";  // unloads the scene
    }
    canvas.hidden = mode !== "plan";
    if (mode !== "plan") return;
    if (plan) { plan.resize(); return; }
    try { plan = planView.create(canvas, await api("GET", "/api/teleop/plan", undefined, { quiet: true })); }
    catch (e) { canvas.hidden = true; $("view-why").textContent = `(the plan view could not load: ${e.message})`; return; }
    if (snapshot.t_ns) plan.update(snapshot);
  }
  document.querySelectorAll("[data-view-mode]").forEach(b => b.addEventListener("click", () => {
    const choice = b.dataset.viewMode;
    if (choice === "auto") localStorage.removeItem(VIEW_KEY); else localStorage.setItem(VIEW_KEY, choice);
    showView(choice);
  }));

  // ---------------------------------------------------------------- people's events
  async function wrongMovement() {
    const out = await api("POST", "/api/events", { type: "wrong_movement", subject_id: SID, source: "experimenter" });
    // the trial as the card, the list and the tablet number it (its index), not its database id
    let on = "";
    if (out.trial_id) {
      try { const t = await api("GET", `/api/trials/${out.trial_id}`, undefined, { quiet: true }); on = ` on trial ${t.index} (${t.task}, ${t.interface})`; }
      catch (e) { on = " on the running trial"; }
    }
    $("wm-ack").textContent = `wrong movement recorded${on} at ${new Date().toLocaleTimeString()}`;
    document.body.dispatchEvent(new Event("trials-changed"));
  }
  $("wrong-movement").addEventListener("click", () => wrongMovement().catch(() => {}));
  document.addEventListener("keydown", ev => {
    if ((ev.key === "w" || ev.key === "W") && !ev.ctrlKey && !ev.metaKey && !ev.altKey
        && !["INPUT", "TEXTAREA", "SELECT"].includes(document.activeElement.tagName)) {
      ev.preventDefault(); wrongMovement().catch(() => {});
    }
  });
  $("note-form").addEventListener("submit", async ev => {
    ev.preventDefault();
    const text = ev.target.text.value.trim();
    if (!text) { showError("A note needs some text."); return; }
    try { await api("POST", "/api/events", { type: "note", text, subject_id: SID, source: "experimenter" }); ev.target.text.value = ""; }
    catch (e) { /* shown */ }
  });

  // ---------------------------------------------------------------- the subject's monitor: a screen pass
  $("screen-link-make").addEventListener("click", async () => {
    try {
      const made = await post(`/api/subjects/${SID}/screen-pass`);
      const url = $("screen-link-url");
      url.value = location.origin + made.link;
      url.hidden = false; url.select();
      $("screen-link-end").hidden = false;
      $("screen-link-state").textContent = `Open it once on the subject's monitor (until ${new Date(made.expires_at).toLocaleTimeString()}); a new link ends this one.`;
    } catch (e) { /* shown */ }
  });
  $("screen-link-end").addEventListener("click", async () => {
    try {
      const r = await post(`/api/subjects/${SID}/screen-pass/end`);
      $("screen-link-url").hidden = true;
      $("screen-link-end").hidden = true;
      $("screen-link-state").textContent = r.ended.length ? "The subject's screen is signed out." : "No subject screen was signed in.";
    } catch (e) { /* shown */ }
  });

  // ---------------------------------------------------------------- corrections (audited, with a reason)
  document.addEventListener("click", ev => {
    const b = ev.target.closest("[data-correct]");
    if (!b) return;
    const dialog = $("correct-dialog");
    $("cd-trial").textContent = b.dataset.correct;
    dialog.dataset.trial = b.dataset.correct;
    $("correct-form").reset();
    dialog.showModal();
  });
  $("correct-dialog").addEventListener("close", async () => {
    const dialog = $("correct-dialog");
    if (dialog.returnValue !== "ok") return;
    const f = $("correct-form");
    const field = f.field.value, raw = f.value.value.trim();
    const value = field === "status" ? raw : Number(raw);
    try {
      await api("PATCH", `/api/trials/${dialog.dataset.trial}`, { [field]: value, reason: f.reason.value.trim() });
      document.body.dispatchEvent(new Event("trials-changed"));
    } catch (e) { /* shown */ }
  });

  // ---------------------------------------------------------------- start
  makePlots();
  loadZeroBands();
  showView(["3d", "plan"].includes(localStorage.getItem(VIEW_KEY)) ? localStorage.getItem(VIEW_KEY) : "auto");
  station.live("/ws/state", snap => {
    snapshot = snap; pushSignal(snap); trialLive(snap); safety(snap);
    if (plan && !$("view-plan").hidden) plan.update(snap);
  });
  refresh(true);
  setInterval(() => refresh(false), 1000);
  status(); setInterval(status, 1000);
  eyeChecks(); setInterval(eyeChecks, 1000);
})();
