// One study, followed incrementally: the first refresh reads every trial and learning-curve
// point once; later ones read only the trials that may have changed (?updated_since) and the
// points added since (?after_id), so ten tabs on a big study stay cheap for the server.
import { all, get, post } from "../api.js";
import { chart, color, setData } from "../charts.js";
import { MIN_TRIALS, importance } from "../importance.js";
import * as population from "../population.js";
import { progress } from "./studies.js";
import {
  FINISHED, armLabel, armOf, duration, h, label, link, num, paramValue, stateBadge,
  trialDuration, unitOf, withUnit,
} from "../util.js";

export const NAV = "studies";
const MAX_CURVES = 40; // the running trials and the best finished ones, up to this many
const MARGIN_MS = 60_000; // for transactions that commit a little after their timestamps
const REREAD_POLLS = 2; // re-read the points of the last polls: ids can commit out of order

export function mount(root, id) {
  const el = {
    head: h("div", { class: "study-head" }),
    history: h("canvas", { id: "chart-history" }),
    curves: h("canvas", { id: "chart-curves" }),
    scatter: h("canvas", { id: "chart-params" }),
    importance: h("canvas", { id: "chart-importance" }),
    importanceNote: h("p", { class: "muted small", id: "importance-note" }),
    curveMetric: h("select", { id: "curve-metric", "aria-label": "curve metric" }),
    curveNote: h("p", { class: "muted small", id: "curve-note" }),
    param: h("select", { id: "param-select", "aria-label": "parameter" }),
    stateFilter: h("select", { id: "state-filter", "aria-label": "state filter" },
      h("option", { value: "" }, "all states"),
      ["completed", "active", "queued", "infeasible", "failed", "stopped"].map((s) => h("option", { value: s }, s))),
    textFilter: h("input", { id: "text-filter", type: "search", placeholder: "filter: worker, parameter, number" }),
    table: h("div", { class: "table-wrap", id: "trial-table" }),
    count: h("span", { class: "muted small", id: "trial-count" }),
    population: h("div"), // a population study's section, once the study says it is one
  };
  const panel = (title, canvas, ...extra) => h("section", { class: "card chart-card" },
    h("div", { class: "chart-title" }, h("h2", {}, title), ...extra.filter((e) => e.tagName === "SELECT")),
    h("div", { class: "chart-box" }, canvas), ...extra.filter((e) => e.tagName !== "SELECT"));
  root.append(el.head,
    h("div", { class: "charts" },
      panel("Optimization history", el.history),
      panel("Learning curves", el.curves, el.curveMetric, el.curveNote),
      panel("Parameter vs fitness", el.scatter, el.param),
      panel("Parameter importance", el.importance, el.importanceNote)),
    el.population,
    h("section", { class: "card" },
      h("div", { class: "chart-title" }, h("h2", {}, "Trials"), el.count),
      h("div", { class: "filters" }, el.stateFilter, el.textFilter),
      el.table));
  const st = {
    id, el, study: null, trials: new Map(), curves: new Map(), since: 0, cursors: [],
    sort: { key: "number", dir: 1 }, charts: null, dirty: true, curvesDirty: false, pop: null,
  };
  const rerender = () => { st.dirty = true; render(st); };
  for (const c of [el.curveMetric, el.param, el.stateFilter]) c.addEventListener("change", rerender);
  el.textFilter.addEventListener("input", rerender);
  return st;
}

export function unmount(st) {
  if (st.charts) Object.values(st.charts).forEach((c) => c.destroy());
  if (st.pop) population.unmount(st.pop);
}

export async function refresh(st) {
  const study = await get(`/studies/${st.id}`);
  const changed = !st.study || study.state !== st.study.state || JSON.stringify(study.counts) !== JSON.stringify(st.study.counts);
  if (changed) st.dirty = true;
  st.study = study;
  await loadTrials(st);
  await loadPoints(st);
  if (population.isPopulation(study)) {
    if (!st.pop) st.pop = population.mount(st.el.population, study);
    // A finished study makes no more decisions: read them once more when it finishes, then stop.
    if (changed || study.state === "running") await population.load(st.pop, st.id);
  }
  render(st);
}

async function loadTrials(st) {
  const base = `/studies/${st.id}/trials`;
  const first = st.trials.size === 0 && st.since === 0;
  const params = first ? {} : { updated_since: new Date(st.since - MARGIN_MS).toISOString() };
  const changed = await all(base, "trials", params);
  const seen = new Set(changed.map((t) => t.id));
  // A trial open last time and absent now finished before the window: read it alone (rare).
  const missed = first ? [] : [...st.trials.values()].filter(
    (t) => !FINISHED.includes(t.state) && !seen.has(t.id));
  for (const t of missed) changed.push(await get(`/trials/${t.id}`));
  for (const t of changed) {
    const old = st.trials.get(t.id);
    if (old && old.attempt !== t.attempt) {
      // A new attempt: the server dropped the old curve; take the trial's current points.
      const full = await get(`/trials/${t.id}`);
      st.curves.set(t.id, new Map(full.measurements.map((m) => [m.step, m.metrics])));
      st.curvesDirty = true;
    }
    const fresh = { ...t, measurements: [] };
    if (!old || JSON.stringify(old) !== JSON.stringify(fresh)) st.dirty = true;
    st.trials.set(t.id, fresh);
    for (const k of ["created_at", "started_at", "completed_at"]) {
      if (t[k]) st.since = Math.max(st.since, Date.parse(t[k]));
    }
  }
}

async function loadPoints(st) {
  // From the cursor of a few polls back (the first load's, at first): never the whole study again.
  const n = st.cursors.length;
  let after = n ? st.cursors[Math.max(0, n - 1 - REREAD_POLLS)] : 0;
  for (;;) {
    const page = await get(`/studies/${st.id}/measurements`, { after_id: after, limit: 5000 });
    for (const m of page.measurements) {
      if (!st.curves.has(m.trial_id)) st.curves.set(m.trial_id, new Map());
      const curve = st.curves.get(m.trial_id);
      const old = curve.get(m.step);
      if (!old || JSON.stringify(old) !== JSON.stringify(m.metrics)) st.curvesDirty = true;
      curve.set(m.step, m.metrics);
    }
    after = page.last_id;
    if (!page.more) break;
  }
  st.cursors.push(Math.max(after, st.cursors.at(-1) || 0));
  if (st.cursors.length > 10) st.cursors.shift();
}

// --- rendering -----------------------------------------------------------------------------

function render(st) {
  if (!st.study || !(st.dirty || st.curvesDirty || st.pop?.dirty)) return;
  const s = st.study;
  const unit = unitOf(s, s.metric);
  const trials = [...st.trials.values()].sort((a, b) => a.number - b.number);
  const done = trials.filter((t) => t.state === "completed" && t.value !== null);
  if (!st.charts) st.charts = makeCharts(st, s, unit);
  renderCurves(st, s, trials);
  // Each member's last step comes from its curve, so new points redraw this section too.
  if (st.pop) population.render(st.pop, s, trials, st.curves);
  st.curvesDirty = false;
  if (!st.dirty) return; // new points only: the trials, and so the rest, are as they were
  st.dirty = false;
  renderHead(st, s, unit);
  renderHistory(st, s, done, unit);
  renderScatter(st, s, done, unit);
  renderImportance(st, s, done);
  renderTable(st, s, trials, unit);
}

function renderHead(st, s, unit) {
  const arm = armOf(s);
  const stop = s.state === "running"
    ? h("button", { class: "danger", id: "stop-study", onclick: () => confirmStop(st) }, "Stop study")
    : null;
  const finished = FINISHED.reduce((n, k) => n + (s.counts[k] || 0), 0);
  const best = s.best_trial;
  document.title = `${s.name} · autorl`;
  st.el.head.replaceChildren(
    h("div", { class: "crumbs" }, link("#/", "Studies"), " / ",
      arm ? `${arm.experiment} · ${armLabel(arm.arm, s)}` : s.name),
    h("div", { class: "title-row" }, h("h1", {}, s.name), stateBadge(s.state), stop),
    h("dl", { class: "facts" },
      fact("objective", `${s.goal} ${label(s.metric, unit)}`),
      fact("best", best ? h("span", {}, withUnit(best.value, unit), " (", link(`#/trials/${best.id}`, `trial ${best.number}`), ")") : "—"),
      fact("algorithm", s.algorithm),
      fact("parallel", String(s.parallel_trials)),
      s.config.task ? fact("task", `${s.config.task} · ${s.config.algorithm || ""} · search ${s.config.search || "—"}`) : null,
      fact("progress", progress(s, finished))));
}

const fact = (k, v) => h("div", {}, h("dt", {}, k), h("dd", {}, v));

function confirmStop(st) {
  const dialog = h("dialog", { id: "confirm-stop", class: "card" },
    h("h2", {}, `Stop study ${st.study.name}?`),
    h("p", {}, "No new trials are handed out; queued trials are stopped and running ones are told to stop. This cannot be undone."),
    h("form", { method: "dialog", class: "dialog-buttons" },
      h("button", { value: "cancel", id: "stop-cancel" }, "Cancel"),
      h("button", { value: "stop", class: "danger", id: "stop-confirm" }, "Stop the study")));
  dialog.addEventListener("close", async () => {
    dialog.remove();
    if (dialog.returnValue !== "stop") return;
    try {
      st.study = await post(`/studies/${st.id}/stop`);
      st.dirty = true;
      await refresh(st);
    } catch (err) {
      st.el.head.append(h("p", { class: "error", id: "stop-error", role: "alert" }, `Not stopped: ${err.message}`));
    }
  });
  document.body.append(dialog);
  dialog.showModal();
}

function makeCharts(st, s, unit) {
  const yTitle = label(s.metric, unit);
  const open = (ev, els, ch) => {
    const p = els[0] && ch.data.datasets[els[0].datasetIndex].data[els[0].index];
    if (p && p.id) location.hash = `#/trials/${p.id}`;
  };
  const pointTip = { callbacks: { label: (c) => c.raw.tip || `${num(c.raw.x)}, ${num(c.raw.y)}` } };
  return {
    history: chart(st.el.history, "scatter", { xTitle: "trial number", xInteger: true, yTitle, legend: true, tooltip: pointTip, onClick: open }),
    curves: chart(st.el.curves, "line", { xTitle: "training step", yTitle, tooltip: pointTip }),
    scatter: chart(st.el.scatter, "scatter", { yTitle, tooltip: pointTip, onClick: open }),
    importance: chart(st.el.importance, "bar", { indexAxis: "y", xTitle: "share of fitness variance explained (η²)" }),
  };
}

function renderHistory(st, s, done, unit) {
  const better = s.goal === "maximize" ? Math.max : Math.min;
  let best = null;
  const bestLine = done.map((t) => {
    best = best === null ? t.value : better(best, t.value);
    return { x: t.number, y: best };
  });
  setData(st.charts.history, [
    { label: "trial", data: done.map((t) => ({ x: t.number, y: t.value, id: t.id, tip: `trial ${t.number}: ${withUnit(t.value, unit)}` })), backgroundColor: color(0), pointRadius: 4 },
    { label: "best so far", type: "line", data: bestLine, borderColor: color(1), backgroundColor: color(1), stepped: true, pointRadius: 0, borderWidth: 2 },
  ]);
}

function metricsOf(curves) {
  const keys = new Set();
  for (const c of curves.values()) for (const m of c.values()) Object.keys(m).forEach((k) => keys.add(k));
  return [...keys].sort();
}

function fillSelect(select, values, preferred) {
  const now = [...select.options].map((o) => o.value);
  if (JSON.stringify(now) === JSON.stringify(values)) return;
  const keep = select.value || preferred;
  select.replaceChildren(...values.map((v) => h("option", { value: v }, v)));
  select.value = values.includes(keep) ? keep : values[0] || "";
}

function renderCurves(st, s, trials) {
  const metrics = metricsOf(st.curves);
  fillSelect(st.el.curveMetric, metrics, metrics.includes(s.metric) ? s.metric : "fitness");
  const metric = st.el.curveMetric.value;
  const withCurve = trials.filter((t) => (st.curves.get(t.id) || new Map()).size > 0);
  const running = withCurve.filter((t) => t.state === "active");
  const sign = s.goal === "maximize" ? -1 : 1;
  const finished = withCurve.filter((t) => t.state !== "active")
    .sort((a, b) => sign * ((a.value ?? -sign * Infinity) - (b.value ?? -sign * Infinity)));
  const shown = [...running, ...finished].slice(0, MAX_CURVES);
  const unit = unitOf(s, metric);
  const datasets = shown.map((t, i) => ({
    label: `trial ${t.number}`,
    data: [...st.curves.get(t.id).entries()].filter(([, m]) => metric in m).sort((a, b) => a[0] - b[0])
      .map(([step, m]) => ({ x: step, y: m[metric], tip: `trial ${t.number} @ ${num(step)}: ${withUnit(m[metric], unit)}` })),
    borderColor: color(i),
    backgroundColor: color(i),
    borderWidth: t.state === "active" ? 2.5 : 1.2,
    borderDash: t.state === "active" ? [6, 3] : undefined,
    pointRadius: 1.5,
    trialId: t.id,
  }));
  setData(st.charts.curves, datasets, { yTitle: label(metric, unit) });
  st.el.curveNote.textContent = withCurve.length === 0
    ? "No learning-curve points yet."
    : `${shown.length} of ${withCurve.length} curves: running trials dashed, then the best finished ones.`;
}

function renderScatter(st, s, done, unit) {
  fillSelect(st.el.param, s.parameters.map((p) => p.name), null);
  const p = s.parameters.find((q) => q.name === st.el.param.value);
  if (!p) {
    setData(st.charts.scatter, [], { xTitle: "this study has no parameters" });
    return;
  }
  const cats = p.type === "categorical" ? p.values.map(String) : null;
  const data = done.map((t) => {
    const v = t.parameters[p.name];
    return { x: cats ? cats.indexOf(String(v)) : v, y: t.value, id: t.id,
      tip: `trial ${t.number}: ${p.name}=${paramValue(v)}, ${withUnit(t.value, unit)}` };
  });
  const ch = st.charts.scatter;
  ch.options.scales.x.ticks = cats ? { stepSize: 1, callback: (v) => cats[v] ?? "" } : {};
  setData(ch, [{ label: p.name, data, backgroundColor: color(2), pointRadius: 4 }], {
    xTitle: `${p.name}${p.scale === "log" ? " (log scale)" : ""}`,
    xType: p.scale === "log" ? "logarithmic" : "linear",
  });
}

function renderImportance(st, s, done) {
  const note = st.el.importanceNote;
  if (s.parameters.length === 0 || done.length < MIN_TRIALS) {
    setData(st.charts.importance, [], { labels: [] });
    note.textContent = s.parameters.length === 0
      ? "This study searches no parameters."
      : `Shown from ${MIN_TRIALS} completed trials on (${done.length} so far).`;
    return;
  }
  const imp = importance(s.parameters, done).sort((a, b) => b.value - a.value);
  setData(st.charts.importance, [{ label: "η²", data: imp.map((i) => i.value), backgroundColor: color(3) }],
    { labels: imp.map((i) => i.name) });
  note.textContent = `Each parameter alone, over ${done.length} completed trials (binned correlation ratio; interactions not counted).`;
}

// --- the trial table -----------------------------------------------------------------------

function columns(s, trials, unit) {
  const metricKeys = new Set();
  for (const t of trials) for (const k of Object.keys(t.metrics || {})) metricKeys.add(k);
  const extra = [...metricKeys].filter((k) => k !== s.metric && !k.endsWith("_std")).sort().slice(0, 5);
  return [
    { key: "number", title: "#", get: (t) => t.number, show: (t) => link(`#/trials/${t.id}`, String(t.number)) },
    { key: "state", title: "state", get: (t) => t.state, show: (t) => stateBadge(t.state) },
    ...s.parameters.map((p) => ({ key: `p:${p.name}`, title: p.name, get: (t) => t.parameters[p.name], show: (t) => paramValue(t.parameters[p.name]), num: p.type !== "categorical" })),
    { key: "value", title: s.metric, get: (t) => t.value, show: (t) => withUnit(t.value, unit), num: true },
    ...extra.map((k) => ({ key: `m:${k}`, title: k, get: (t) => t.metrics?.[k], show: (t) => withUnit(t.metrics?.[k], unitOf(s, k)), num: true })),
    { key: "worker", title: "worker", get: (t) => t.worker_id || "", show: (t) => t.worker_id || "—" },
    { key: "attempt", title: "attempt", get: (t) => t.attempt, show: (t) => String(t.attempt), num: true },
    { key: "duration", title: "duration", get: (t) => trialDuration(t), show: (t) => duration(trialDuration(t)), num: true },
  ];
}

function renderTable(st, s, trials, unit) {
  const cols = columns(s, trials, unit);
  const state = st.el.stateFilter.value;
  const text = st.el.textFilter.value.trim().toLowerCase();
  const rows = trials.filter((t) => (!state || t.state === state) && (!text || [
    String(t.number), t.worker_id || "", ...Object.entries(t.parameters).map(([k, v]) => `${k}=${v}`),
  ].some((x) => x.toLowerCase().includes(text))));
  const col = cols.find((c) => c.key === st.sort.key) || cols[0];
  const dir = st.sort.dir;
  rows.sort((a, b) => {
    const x = col.get(a), y = col.get(b);
    if (x === y) return a.number - b.number;
    if (x === null || x === undefined) return 1;
    if (y === null || y === undefined) return -1;
    return (x < y ? -1 : 1) * dir;
  });
  const head = h("tr", {}, cols.map((c) => h("th", {
    class: `sortable${c.num ? " num" : ""}`, dataset: { key: c.key },
    "aria-sort": c.key === st.sort.key ? (dir > 0 ? "ascending" : "descending") : undefined,
    onclick: () => {
      st.sort = { key: c.key, dir: st.sort.key === c.key ? -st.sort.dir : 1 };
      st.dirty = true;
      render(st);
    },
  }, c.title, c.key === st.sort.key ? (dir > 0 ? " ▲" : " ▼") : "")));
  const body = h("tbody", {}, rows.map((t) => h("tr", { dataset: { trialId: t.id, state: t.state } },
    cols.map((c) => h("td", { class: c.num ? "num" : undefined }, c.show(t))))));
  st.el.table.replaceChildren(h("table", { class: "grid", id: "trials" }, h("thead", {}, head), body));
  st.el.count.textContent = `${rows.length} of ${trials.length} trials`;
}
