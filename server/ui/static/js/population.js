// The population section of a study page (PBT, PB2): each member's θ over its training steps
// (the learned reward schedule) and the lineage of the best member's network, both read from
// the study's decisions (GET /studies/{id}/population). Decisions are only ever added, so while
// the study runs the page reads them again on each refresh and redraws when their count grows.
import { get } from "./api.js";
import { chart, color, setData } from "./charts.js";
import { h, link, num, paramValue } from "./util.js";

export const isPopulation = (s) => !!s.population && s.population.rule !== "none";

const steps = (n) => n.toLocaleString("en-US"); // exact: num() rounds to 4 digits

export function mount(slot, s) {
  const el = {
    note: h("p", { class: "muted small", id: "population-note" }),
    lineageNote: h("p", { class: "muted small", id: "lineage-note" }),
    lineage: h("div", { class: "table-wrap" }),
    exploitCount: h("span", { class: "muted small", id: "exploit-count" }),
    exploits: h("div", { class: "table-wrap scroll" }),
  };
  const boxes = s.parameters.map((p, i) => h("div", { class: "theta" },
    h("h3", {}, p.name),
    h("div", { class: "chart-box small" }, h("canvas", { id: `chart-theta-${i}`, "aria-label": `${p.name} over training steps` }))));
  slot.append(h("section", { class: "card", id: "population" },
    h("div", { class: "chart-title" }, h("h2", {}, `Population (${s.population.rule})`)),
    el.note,
    h("div", { class: "theta-charts" }, boxes),
    h("div", { class: "charts" },
      h("div", {}, h("h3", {}, "Lineage of the best member"), el.lineageNote, el.lineage),
      h("div", {}, h("div", { class: "chart-title" }, h("h3", {}, "Exploits"), el.exploitCount), el.exploits))));
  const tooltip = { callbacks: { label: (c) => c.raw.tip } };
  const charts = s.parameters.map((p, i) => {
    const ch = chart(boxes[i].querySelector("canvas"), "line", { xTitle: "member's training step", tooltip });
    if (p.type === "categorical") ch.options.scales.y.ticks = { stepSize: 1, callback: (v) => p.values.map(String)[v] ?? "" };
    if (p.scale === "log") ch.options.scales.y.type = "logarithmic";
    return ch;
  });
  return { el, charts, events: [], dirty: true };
}

export function unmount(pop) {
  pop.charts.forEach((c) => c.destroy());
}

export async function load(pop, studyId) {
  const { events } = await get(`/studies/${studyId}/population`);
  if (events.length !== pop.events.length) pop.dirty = true;
  pop.events = events;
}

// --- the model: pure functions of the decisions, the trials and their curves -----------------

// Each member's decisions by step (a member has at most one per step).
function byMember(events) {
  const out = new Map();
  for (const e of events) {
    if (!out.has(e.trial_id)) out.set(e.trial_id, []);
    out.get(e.trial_id).push(e);
  }
  for (const mine of out.values()) mine.sort((a, b) => a.step - b.step);
  return out;
}

// The decision in effect at `step`: the last one made at or before it (null: none yet).
const lastAt = (mine, step) => mine.findLast((e) => e.step <= step) || null;

// θ at `step`: each decision's parameters hold from its step on; before the first, the ones it
// started from. A member with no decision has its trial's (an exploit would have changed them).
function thetaAt(trial, mine, step) {
  const e = lastAt(mine, step);
  if (e) return e.parameters;
  return mine.length ? mine[0].parameters_before : trial.parameters;
}

// The last step a member is known to have reached: its curve's or its decisions'.
function lastStep(curve, mine) {
  return Math.max(0, ...(curve ? curve.keys() : []), ...mine.map((e) => e.step));
}

// The member whose network the study's result is: the best completed trial (the server's, by
// the study's goal); while none is, the one with the best latest fitness (the rule's,
// larger-is-better already).
function bestMember(s, members) {
  if (s.best_trial) return { id: s.best_trial.id, why: "the best completed trial" };
  let best = null;
  for (const [id, mine] of members) {
    const f = mine.at(-1).fitness;
    if (f !== null && (best === null || f > best.f)) best = { id, f };
  }
  return best && { id: best.id, why: "no member has completed yet: the best latest fitness" };
}

// The stretches of training member `id`'s network went through up to step `end`, oldest first.
// Its last exploit at or before `end` (made before decision `before`, the one that copied this
// member's checkpoint) replaced the network by the donor's at the donor's `source_step`, so the
// stretches before it are the donor's, found the same way; decision ids only fall, so it ends.
function lineage(members, id, end, before = Infinity) {
  const mine = (members.get(id) || []).filter((e) => e.id < before && e.step <= end);
  const last = mine.findLast((e) => e.action === "exploit" && e.source_trial_id !== null);
  const own = { trialId: id, from: last ? last.step : 0, to: end };
  if (!last) return [own];
  const earlier = lineage(members, last.source_trial_id, last.source_step, last.id);
  return [...earlier.filter((seg) => seg.to > seg.from), own];
}

// --- rendering -----------------------------------------------------------------------------

export function render(pop, s, trials, curves) {
  pop.dirty = false;
  const members = byMember(pop.events);
  const shown = trials.filter((t) => t.state !== "queued" || members.has(t.id));
  const exploits = pop.events.filter((e) => e.action === "exploit");
  pop.el.note.textContent = pop.events.length === 0
    ? "No decisions yet: every member trains with its first θ until its first report."
    : `${pop.events.length} decisions (${exploits.length} exploits) over ${shown.length} members; every ${steps(s.population.interval)} steps a member of the bottom ${num(s.population.quantile)} copies one of the top. The best member's line is drawn thick.`;
  const best = bestMember(s, members);
  s.parameters.forEach((p, i) => setData(pop.charts[i], schedule(p, shown, members, curves, best)));
  const byId = new Map(trials.map((t) => [t.id, t]));
  renderLineage(pop, s, byId, members, curves, best);
  renderExploits(pop, byId, exploits);
}

function schedule(p, shown, members, curves, best) {
  const y = p.type === "categorical" ? (v) => p.values.map(String).indexOf(String(v)) : (v) => v;
  return shown.map((t, i) => {
    const mine = members.get(t.id) || [];
    const end = lastStep(curves.get(t.id), mine);
    const at = (step, v) => ({ x: step, y: y(v), tip: `trial ${t.number} @ ${steps(step)}: ${p.name}=${paramValue(v)}` });
    const data = [at(0, thetaAt(t, mine, 0)[p.name]), ...mine.map((e) => at(e.step, e.parameters[p.name]))];
    if (end > data.at(-1).x) data.push(at(end, thetaAt(t, mine, end)[p.name]));
    const mark = best && best.id === t.id;
    return {
      label: `trial ${t.number}`, data, stepped: true, trialId: t.id, // each value holds until the next point
      borderColor: color(i), backgroundColor: color(i), borderWidth: mark ? 3 : 1.2, pointRadius: mark ? 2.5 : 1.5,
    };
  });
}

function renderLineage(pop, s, byId, members, curves, best) {
  if (!best) {
    pop.el.lineageNote.textContent = "Shown from the first report on.";
    pop.el.lineage.replaceChildren();
    return;
  }
  const top = byId.get(best.id);
  const segments = lineage(members, best.id, lastStep(curves.get(best.id), members.get(best.id) || []));
  pop.el.lineageNote.textContent = `The network of trial ${top ? top.number : best.id} (${best.why}) was trained by these members in turn, oldest first: each exploit copied a donor's checkpoint.`;
  const head = h("tr", {}, h("th", {}, "member"), h("th", { class: "num" }, "steps"),
    s.parameters.map((p) => h("th", { class: "num" }, p.name)), h("th", { class: "num" }, "generation"));
  const rows = segments.map((seg) => {
    const t = byId.get(seg.trialId);
    const mine = members.get(seg.trialId) || [];
    const theta = t ? thetaAt(t, mine, seg.from) : {};
    const e = lastAt(mine, seg.from);
    return h("tr", { dataset: { trialId: seg.trialId, from: seg.from, to: seg.to } },
      h("td", {}, memberLink(t, seg.trialId)),
      h("td", { class: "num" }, `${steps(seg.from)}–${steps(seg.to)}`),
      s.parameters.map((p) => h("td", { class: "num" }, paramValue(theta[p.name]))),
      h("td", { class: "num" }, String(e ? e.generation : 0)));
  });
  pop.el.lineage.replaceChildren(h("table", { class: "grid", id: "lineage" }, h("thead", {}, head), h("tbody", {}, rows)));
}

function renderExploits(pop, byId, exploits) {
  pop.el.exploitCount.textContent = `${exploits.length} exploit${exploits.length === 1 ? "" : "s"}`;
  const head = h("tr", {}, h("th", { class: "num" }, "step"), h("th", {}, "member ← donor"),
    h("th", { class: "num" }, "donor's step"), h("th", {}, "why"));
  const rows = exploits.map((e) => h("tr", { dataset: { trialId: e.trial_id, step: e.step } },
    h("td", { class: "num" }, steps(e.step)),
    h("td", {}, memberLink(byId.get(e.trial_id), e.trial_id), " ← ", memberLink(byId.get(e.source_trial_id), e.source_trial_id)),
    h("td", { class: "num" }, e.source_step === null ? "—" : steps(e.source_step)),
    h("td", { class: "reason" }, e.reason)));
  pop.el.exploits.replaceChildren(h("table", { class: "grid", id: "exploits" }, h("thead", {}, head), h("tbody", {}, rows)));
}

const memberLink = (t, id) => link(`#/trials/${id}`, t ? `trial ${t.number}` : `trial id ${id}`);
