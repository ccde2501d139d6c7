// The admin page: studies and subjects with their progress, the exports, the study report, accounts.
"use strict";
(() => {
  const { api, el } = station;
  const $ = id => document.getElementById(id);

  async function studies() {
    const list = await api("GET", "/api/studies");
    const box = $("studies");
    if (!list.length) { box.replaceChildren(el("p", { class: "hint" }, "No study yet: an experimenter creates one.")); return; }
    const parts = [];
    for (const s of list) {
      const subjects = await api("GET", `/api/studies/${s.id}/subjects`);
      const rows = await Promise.all(subjects.map(async sub => {
        const next = await api("GET", `/api/subjects/${sub.id}/next-action`, undefined, { quiet: true }).catch(() => null);
        const lines = next ? next.progress.lines : [];
        const done = lines.reduce((n, l) => n + Math.min(l.done, l.required), 0), need = lines.reduce((n, l) => n + l.required, 0);
        return el("tr", {}, el("td", {}, sub.code), el("td", {}, sub.schedule ? sub.schedule.interface_order.replace(",", " → ") : "–"),
          el("td", {}, next ? (next.action.kind === "done" ? "done" : `day ${next.action.day ?? "–"}: ${next.action.kind.replaceAll("_", " ")}`) : "–"),
          el("td", { class: "num" }, need ? `${Math.round(100 * done / need)} %` : "–"));
      }));
      parts.push(el("h3", {}, `${s.name} `, el("span", { class: "hint" }, `(${s.definition_name}, ${subjects.length} subjects)`)),
        el("table", {}, el("thead", {}, el("tr", {}, el("th", {}, "subject"), el("th", {}, "interfaces"), el("th", {}, "now"), el("th", { class: "num" }, "progress"))),
          el("tbody", {}, ...rows)));
    }
    box.replaceChildren(...parts);
  }

  async function exports() {
    const e = await api("GET", "/api/export");
    $("export-files").replaceChildren(...e.files.map(f => el("a", { href: f, download: true }, f.split("/").pop())));
  }

  async function accounts() {
    const list = await api("GET", "/api/accounts");
    const me = document.querySelector("[data-testid=who]")?.textContent.split(" · ")[0];
    $("accounts").replaceChildren(el("table", {},
      el("thead", {}, el("tr", {}, el("th", {}, "name"), el("th", {}, "role"), el("th", {}, "state"), el("th", {}, "last sign-in"), el("th", {}, ""))),
      el("tbody", {}, ...list.map(a => el("tr", { "data-account": a.name }, el("td", {}, a.name), el("td", {}, a.role),
        el("td", {}, el("span", { class: "pill " + (a.disabled ? "bad" : "ok") }, a.disabled ? "disabled" : "active")),
        el("td", {}, a.last_sign_in_at ? new Date(a.last_sign_in_at).toLocaleString() : "never"),
        el("td", {}, el("div", { class: "row-actions" },
          a.name === me ? el("span", { class: "hint" }, "you") : el("button", { type: "button", testid: `account-toggle-${a.name}`, onclick: async () => {
            await api("PATCH", `/api/accounts/${a.name}`, { disabled: !a.disabled }); accounts();
          } }, a.disabled ? "Enable" : "Disable"),
          el("button", { type: "button", testid: `account-token-${a.name}`, onclick: async () => {
            const t = await api("POST", `/api/accounts/${a.name}/tokens`);
            $("token-out").replaceChildren(`API token for ${t.name} (shown once; send as "Authorization: Bearer …"): `, el("code", {}, t.token));
            if (shownTokens === a.name) tokens(a.name);
          } }, "New API token"),
          el("button", { type: "button", testid: `account-tokens-${a.name}`, onclick: () => tokens(a.name) }, "Tokens"),
          a.failed_sign_ins > 0 ? el("button", { type: "button", testid: `account-unlock-${a.name}`,
            title: `${a.failed_sign_ins} wrong password(s) in a row`, onclick: async () => {
              await api("POST", `/api/accounts/${a.name}/unlock`); accounts();
            } }, `Unlock (${a.failed_sign_ins} wrong)`) : null)))))));
  }

  // one account's API tokens: when made, last used (to the minute), and a revoke button each (audited)
  let shownTokens = null;
  async function tokens(name) {
    shownTokens = name;
    const list = await api("GET", `/api/accounts/${name}/tokens`);
    const when = t => t ? new Date(t).toLocaleString() : "never";
    $("token-list").replaceChildren(el("h3", {}, `API tokens of ${name}`), list.length === 0 ? el("p", { class: "hint" }, "none") :
      el("table", {},
        el("thead", {}, el("tr", {}, el("th", {}, "id"), el("th", {}, "created"), el("th", {}, "last used"), el("th", {}, "state"), el("th", {}, ""))),
        el("tbody", {}, ...list.map(t => el("tr", { testid: `token-row-${t.id}` }, el("td", {}, String(t.id)),
          el("td", {}, when(t.created_at)), el("td", {}, when(t.last_used_at)),
          el("td", {}, el("span", { class: "pill " + (t.revoked ? "bad" : "ok") }, t.revoked ? "revoked" : "active")),
          el("td", {}, t.revoked ? "" : el("button", { type: "button", testid: `token-revoke-${t.id}`, onclick: async () => {
            if (!confirm(`Revoke token ${t.id} of ${name}? Scripts using it stop working.`)) return;
            await api("POST", `/api/accounts/${name}/tokens/${t.id}/revoke`); tokens(name);
          } }, "Revoke")))))));
  }

  $("new-account").addEventListener("submit", async ev => {
    ev.preventDefault();
    const f = ev.target;
    try {
      await api("POST", "/api/accounts", { name: f.name.value.trim(), role: f.role.value, password: f.password.value || null });
      f.reset();
      accounts();
    } catch (e) { /* shown */ }
  });

  // the study report: its state, the page in a frame, and regenerating it (the server works in a thread)
  let reportTimer = null;
  async function report() {
    clearTimeout(reportTimer);
    let r;
    try {
      r = await api("GET", "/api/analysis/report", undefined, { quiet: true });
    } catch (e) {
      $("report-status").textContent = e.message;
      return;
    }
    if (r.study_id === null) {  // a new station
      $("report-status").textContent = "No study yet: the report is made from a study's records.";
      $("report-regenerate").disabled = true;
      return;
    }
    $("report-regenerate").disabled = false;
    const words = {
      none: "Not made yet.",
      running: "Regenerating… (exporting the records and fitting the models)",
      ready: `Made ${r.generated_at ? new Date(r.generated_at).toLocaleString() : ""} by ${r.requested_by || "?"}: ${r.subjects} subjects, ${r.trials} trials, ${r.numbers} numbers.`,
      failed: `Regenerating failed: ${r.error}`,
    };
    $("report-status").textContent = `${r.study_name}: ${words[r.state]}`;
    $("report-regenerate").disabled = r.state === "running";
    for (const [id, href] of [["report-open", r.html], ["report-numbers", r.numbers_csv]]) {
      $(id).hidden = !href;
      if (href) $(id).href = href;
    }
    const frame = $("report-frame");
    frame.hidden = !r.html;
    const src = r.html ? `${r.html}&made=${encodeURIComponent(r.generated_at || "")}` : "";
    if (src && frame.getAttribute("src") !== src) frame.setAttribute("src", src);
    if (r.state === "running") reportTimer = setTimeout(report, 1000);
  }
  $("report-regenerate").addEventListener("click", async () => {
    $("report-regenerate").disabled = true;
    try { await api("POST", "/api/analysis/report"); } catch (e) { /* shown */ }
    report();
  });

  report().catch(() => {});
  studies().catch(() => {});
  exports().catch(() => {});
  accounts().catch(() => {});
})();
