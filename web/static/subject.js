// The subject's monitor: the 3D view full screen, what to do now in plain words, countdowns, and on the
// last day the questionnaire for the subject to fill in themselves.
"use strict";
(() => {
  const { api, el } = station;
  const $ = id => document.getElementById(id);
  const SID = SUBJECT.subject_id;
  const WORDS = { L: "to the left", R: "to the right", F: "forward", B: "backward", TU: "toe up", TD: "toe down",
    S: "supination (turn out)", P: "pronation (turn in)" };
  const IFACE = { pedal: "the pedal", buttons: "the foot buttons" };
  let action = null;     // the next action, polled
  let running = null;    // GET /running: the running capture and trial with the station's clock, and when it came
  let clock = null;      // the running trial's clock on the loop (/ws/state)
  let lastQ = null;

  function say(text) { if ($("s-instruction").textContent !== text) $("s-instruction").textContent = text; }

  // seconds since `iso` on the station's clock: both times come from the station, so no skew enters
  function since(iso) {
    if (!running || !iso) return null;
    return (Date.parse(running.now) - Date.parse(iso)) / 1000 + (performance.now() - running.at) / 1000;
  }

  function questionnaire(a) {
    const box = $("s-q");
    if (lastQ === a.interface) return;
    lastQ = a.interface;
    box.hidden = false;
    const iface = IFACE[a.interface] || a.interface;
    const form = station.questionnaireForm(SUBJECT.questionnaire, async answers => {
      await api("POST", `/api/subjects/${SID}/questionnaires`, { interface: a.interface, answers });
      box.replaceChildren(el("h1", {}, "Thank you."));
      setTimeout(() => { box.hidden = true; lastQ = null; poll(); }, 2000);
    }, { submitText: "Send my answers" });
    box.replaceChildren(el("h1", {}, `About ${iface}`), el("p", {}, SUBJECT.questionnaire.note || ""), form);
  }

  async function poll() {
    if (!SID) return;
    try {
      action = (await api("GET", `/api/subjects/${SID}/next-action`, undefined, { quiet: true })).action;
      if (["capture", "wait_trial_running", "break"].includes(action.kind)) {
        const r = await api("GET", `/api/subjects/${SID}/running`, undefined, { quiet: true });
        running = { ...r, at: performance.now() };
      } else running = null;
    } catch (e) { action = null; }
    if (action && action.kind === "questionnaire") questionnaire(action);
    else { $("s-q").hidden = true; lastQ = null; }
  }

  // What the subject reads now: the instruction, and a countdown with its phase (or none).
  function screen(a) {
    if (!SID) return ["Open this screen from the experimenter's console."];
    if (!a) return ["Please wait for the experimenter."];
    const iface = IFACE[a.interface] || a.interface;
    if (a.kind === "capture") {
      const cap = running && running.capture;
      const push = WORDS[a.direction] || a.direction;
      if (!cap || cap.direction !== a.direction) return [a.direction === "rest" ? "Rest your foot on the pedal, relaxed." :
        `Next: push ${push} and hold it, when the countdown says so.`];
      const at = station.stepAt(station.captureSteps(a), since(cap.started_at));
      const text = { rest: "Rest your foot on the pedal, relaxed. Do not push.", ready: `Get ready to push ${push}…`,
        hold: `Push ${push} and hold it!`, ended: "Done. Relax your foot." }[at.phase];
      return [text, at.phase, at.phase === "ended" ? "" : at.left.toFixed(1) + " s"];
    }
    if (a.kind === "button_round") return [`Press each foot button in turn: ${(a.buttons || []).join(", ")}.`];
    if (a.kind === "practice") return [`Next: a practice with ${iface}, then the ${a.task} task.`];
    if (a.kind === "trial") return [`Next: the ${a.task} task with ${iface}. Wait for the start.`];
    if (a.kind === "wait_trial_running" && a.phase === "practice") {
      const t = running && running.trial;
      const elapsed = clock !== null ? clock : since(t && t.started_at);
      const left = a.duration_s && elapsed !== null ? Math.max(0, a.duration_s - elapsed) : null;
      const text = `Practice: move the robot freely with ${iface}.`;
      return left === null ? [text] : [text, "practice", left.toFixed(0) + " s"];
    }
    if (a.kind === "wait_trial_running") {
      const text = a.task === "peg" ? "Press every button on the board with the pin." : "Guide the ring along the wire to the far plate.";
      if (clock === null) return [text];
      return a.time_limit_s ? [text, "trial", Math.max(0, a.time_limit_s - clock).toFixed(0) + " s"] : [text, "trial", clock.toFixed(0) + " s"];
    }
    if (a.kind === "break") {
      const elapsed = a.started_at ? since(a.started_at) : null;
      if (elapsed === null || !a.duration_s) return ["Break. Relax."];
      const left = a.duration_s - elapsed;
      return left > 0 ? ["Break. Relax.", "break", left.toFixed(0) + " s"] : ["The break is over: wait for the experimenter.", "ended", ""];
    }
    if (a.kind === "questionnaire") return ["Please answer these questions."];
    if (a.kind === "done") return ["Thank you: the study is complete."];
    return ["Please wait for the experimenter."];
  }

  station.live("/ws/state", snap => { clock = snap.run ? snap.run.clock_s : null; });
  function draw() {
    const [text, phase = "", count = ""] = screen(action);
    say(text);
    const node = $("s-count");
    node.dataset.phase = phase;
    node.classList.toggle("hold", phase === "hold");
    if (node.textContent !== count) node.textContent = count;
    // a capture's countdown fills the middle of the screen (the subject does not watch the arm then, A3.3);
    // a practice's, a break's and a trial's stay in the corner, clear of the view
    document.body.classList.toggle("capturing", ["rest", "ready", "hold", "ended"].includes(phase));
    requestAnimationFrame(draw);
  }
  // a capture's first second (get ready) is short: poll its start often while one is due
  async function loop() {
    await poll();
    setTimeout(loop, action && action.kind === "capture" ? 200 : 1000);
  }
  draw();
  loop();
})();

