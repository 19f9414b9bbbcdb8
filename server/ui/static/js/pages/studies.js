// Every study: state, progress by state against max_trials, best value, trials per hour, ETA;
// the arms of an `autorl run` experiment grouped together.
import { all, get } from "../api.js";
import {
  FINISHED, STATES, armLabel, armOf, duration, h, link, num, stateBadge, unitOf, withUnit,
} from "../util.js";

export const NAV = "studies";

export function mount(root) {
  const summary = h("div", { class: "cards", id: "summary" });
  const table = h("div", { class: "table-wrap" });
  root.append(h("h1", {}, "Studies"), summary, table);
  return { summary, table };
}

export async function refresh(st) {
  const [studies, rates, status] = await Promise.all([
    all("/studies", "studies", {}, 100),
    get("/throughput"),
    get("/status"),
  ]);
  const perHour = new Map(rates.studies.map((r) => [r.study_id, r.per_hour]));
  st.summary.replaceChildren(
    card("studies", studies.length),
    card("running", studies.filter((s) => s.state === "running").length),
    card("workers seen", status.workers.length),
    card("trials / hour", num(status.completed_per_hour, 3)),
  );
  const waiting = new Map(status.studies.map((s) => [s.id, s.waiting_for || []]));
  st.table.replaceChildren(studyTable(studies, perHour, waiting));
}

function card(title, value) {
  return h("div", { class: "card stat" }, h("div", { class: "stat-value" }, String(value)),
    h("div", { class: "stat-label" }, title));
}

// Experiments first (their arms in HT, HP, AutoRL, PBT order), then the other studies.
function grouped(studies) {
  const groups = new Map();
  for (const s of studies) {
    const arm = armOf(s);
    const key = arm ? arm.experiment : null;
    if (!groups.has(key)) groups.set(key, []);
    groups.get(key).push({ study: s, arm });
  }
  const order = ["ht", "hp", "autorl", "pbt"];
  const out = [];
  for (const [key, rows] of groups) {
    // A name that only looks like an arm, with no sibling, is not an experiment.
    if (key !== null && (rows.length > 1 || !rows[0].arm.byName)) {
      rows.sort((a, b) => order.indexOf(a.arm.arm) - order.indexOf(b.arm.arm));
      out.push({ experiment: key, rows });
    }
  }
  const rest = studies.filter((s) => !out.some((g) => g.rows.some((r) => r.study === s)));
  if (rest.length) out.push({ experiment: null, rows: rest.map((s) => ({ study: s, arm: null })) });
  return out;
}

function studyTable(studies, perHour, waiting) {
  if (studies.length === 0) {
    return h("p", { class: "empty" }, "No studies yet. Create one with `autorl study create` or `autorl run`.");
  }
  const head = h("tr", {}, ["study", "state", "progress", "best", "trials / hour", "ETA"].map(
    (c) => h("th", {}, c)));
  const body = h("tbody");
  for (const group of grouped(studies)) {
    if (group.experiment !== null) {
      body.append(h("tr", { class: "group" }, h("th", { colspan: 6 }, `experiment ${group.experiment}`)));
    }
    for (const { study, arm } of group.rows) {
      body.append(studyRow(study, arm, perHour.get(study.id), waiting.get(study.id) || []));
    }
  }
  return h("table", { class: "grid", id: "studies" }, h("thead", {}, head), body);
}

// A running study whose requirements no worker seen recently has (`autorl status` says the same).
function waitingNote(requires) {
  if (!requires.length) return null;
  return h("div", { class: "muted small waiting" }, `waiting for a worker with ${requires.join(", ")}`);
}

function studyRow(s, arm, rate, waiting) {
  const finished = FINISHED.reduce((n, k) => n + (s.counts[k] || 0), 0);
  const remaining = Math.max(0, s.max_trials - finished);
  const eta = s.state !== "running" ? "—" : rate > 0 ? duration((remaining / rate) * 3600) : "—";
  const best = s.best_trial ? withUnit(s.best_trial.value, unitOf(s, s.metric)) : "—";
  return h("tr", { dataset: { studyId: s.id } },
    h("td", {}, arm ? h("span", { class: "arm" }, armLabel(arm.arm, s)) : null,
      link(`#/studies/${s.id}`, s.name)),
    h("td", {}, stateBadge(s.state), waitingNote(waiting)),
    h("td", { class: "progress-cell" }, progress(s, finished)),
    h("td", { class: "num" }, best, h("span", { class: "muted" }, ` ${s.metric}`)),
    h("td", { class: "num" }, rate === undefined ? "—" : num(rate, 3)),
    h("td", { class: "num" }, eta));
}

export function progress(s, finished) {
  const bar = h("div", { class: "bar", title: `${finished} of ${s.max_trials} finished` });
  for (const state of STATES) {
    const n = s.counts[state] || 0;
    if (n) bar.append(h("span", { class: `seg state-${state}`, style: `width:${(100 * n) / s.max_trials}%` }));
  }
  const text = STATES.filter((k) => s.counts[k]).map((k) => `${s.counts[k]} ${k}`).join(" · ");
  return h("div", {}, bar, h("div", { class: "muted small" }, `${finished}/${s.max_trials} finished${text ? " — " + text : ""}`));
}
