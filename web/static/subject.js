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
  let deadline = null;   // a countdown the station knows of (a break, a practice, a trial's time limit)
  let lastQ = null;

  const frame = $("view-3d");
  if (frame && frame.tagName === "IFRAME") frame.src = `${location.protocol}//${location.hostname}:${frame.dataset.port}/`;

  function say(text) { $("s-instruction").textContent = text; }

  function questionnaire(a) {
    const box = $("s-q");
    if (lastQ === a.interface) return;
    lastQ = a.interface;
    box.hidden = false;
    const iface = IFACE[a.interface] || a.interface;
    const form = station.questionnaireForm(SUBJECT.questionnaire, async answers => {
      await api("POST", `/api/subjects/${SID}/questionnaires`, { interface: a.interface, answers });
      box.replaceChildren(el("h1", {}, "Thank you."));
      setTimeout(() => { box.hidden = true; lastQ = null; tick(); }, 2000);
    }, { submitText: "Send my answers" });
    box.replaceChildren(el("h1", {}, `About ${iface}`), el("p", {}, SUBJECT.questionnaire.note || ""), form);
  }

  async function tick() {
    if (!SID) { say("Open this screen from the experimenter's console."); return; }
    let next;
    try { next = await api("GET", `/api/subjects/${SID}/next-action`, undefined, { quiet: true }); }
    catch (e) { say("Please wait for the experimenter."); return; }
    const a = next.action;
    if (a.kind !== "questionnaire") { $("s-q").hidden = true; lastQ = null; }
    deadline = null;
    if (a.kind === "capture") say(a.direction === "rest" ? "Rest your foot on the pedal, relaxed." :
      `When asked: push ${WORDS[a.direction] || a.direction} and hold it.`);
    else if (a.kind === "button_round") say(`Press each foot button in turn: ${(a.buttons || []).join(", ")}.`);
    else if (a.kind === "practice") say(`Practice: the ${a.task} task with ${IFACE[a.interface] || a.interface}.`);
    else if (a.kind === "trial") say(`Next: the ${a.task} task with ${IFACE[a.interface] || a.interface}. Wait for the start.`);
    else if (a.kind === "wait_trial_running") {
      say(`${a.task === "peg" ? "Press every button on the board with the pin." : "Guide the ring along the wire to the far plate."}`);
      if (a.phase !== "practice" && a.time_limit_s) deadline = { kind: "trial", limit: a.time_limit_s };
    } else if (a.kind === "break") {
      say("Break. Relax.");
      if (a.started_at && a.duration_s) deadline = { kind: "break", end: Date.parse(a.started_at) + a.duration_s * 1000 };
    } else if (a.kind === "questionnaire") { say("Please answer these questions."); questionnaire(a); }
    else if (a.kind === "done") say("Thank you: the study is complete.");
    else say("Please wait for the experimenter.");
  }

  let clock = null;
  station.live("/ws/state", snap => { clock = snap.run ? snap.run.clock_s : null; });
  function draw() {
    const node = $("s-count");
    if (deadline && deadline.kind === "break") node.textContent = Math.max(0, (deadline.end - Date.now()) / 1000).toFixed(0) + " s";
    else if (deadline && deadline.kind === "trial" && clock !== null) node.textContent = Math.max(0, deadline.limit - clock).toFixed(0) + " s";
    else if (clock !== null) node.textContent = clock.toFixed(0) + " s";
    else node.textContent = "";
    requestAnimationFrame(draw);
  }
  draw();
  tick();
  setInterval(tick, 1000);
})();
