// One trial: parameters, metrics, learning curve, lease and attempt, policy download, and the
// command that renders its video.
import { blob, get } from "../api.js";
import { chart, color, setData } from "../charts.js";
import {
  FINISHED, ago, duration, h, label, link, num, paramValue, stateBadge, trialDuration, unitOf,
  when, withUnit,
} from "../util.js";

export const NAV = "studies";

export function mount(root, id) {
  const el = {
    head: h("div", { class: "study-head" }),
    facts: h("section", { class: "card" }),
    params: h("section", { class: "card" }),
    metrics: h("section", { class: "card" }),
    curve: h("canvas", { id: "chart-trial-curve" }),
    curveMetric: h("select", { id: "trial-curve-metric", "aria-label": "curve metric" }),
    actions: h("section", { class: "card", id: "trial-actions" }),
  };
  root.append(el.head,
    h("div", { class: "charts" },
      h("section", { class: "card chart-card" },
        h("div", { class: "chart-title" }, h("h2", {}, "Learning curve"), el.curveMetric),
        h("div", { class: "chart-box" }, el.curve)),
      el.facts),
    h("div", { class: "charts" }, el.params, el.metrics),
    el.actions);
  const st = { id, el, trial: null, study: null, chart: null };
  el.curveMetric.addEventListener("change", () => renderCurve(st));
  return st;
}

export function unmount(st) {
  if (st.chart) st.chart.destroy();
}

// The rest of a curve longer than what GET /trials/{id} carries, a page at a time.
async function wholeCurve(id, points) {
  const out = [...points];
  for (;;) {
    const after = out.length ? out[out.length - 1].step : -1;
    const page = await get(`/trials/${id}/measurements`, { after_step: after, limit: 1000 });
    out.push(...page.measurements);
    if (!page.more || page.measurements.length === 0) return out;
  }
}

export async function refresh(st) {
  const trial = await get(`/trials/${st.id}`);
  if (trial.measurements_more) trial.measurements = await wholeCurve(st.id, trial.measurements);
  if (!st.study) st.study = await get(`/studies/${trial.study_id}`);
  const changed = JSON.stringify(trial) !== JSON.stringify(st.trial);
  st.trial = trial;
  if (changed) render(st);
  else renderFacts(st); // the relative times move on
}

function render(st) {
  const { trial: t, study: s } = st;
  const unit = unitOf(s, s.metric);
  document.title = `trial ${t.number} of ${s.name} · autorl`;
  st.el.head.replaceChildren(
    h("div", { class: "crumbs" }, link("#/", "Studies"), " / ", link(`#/studies/${s.id}`, s.name), ` / trial ${t.number}`),
    h("div", { class: "title-row" }, h("h1", {}, `Trial ${t.number}`), stateBadge(t.state),
      h("span", { class: "big" }, t.value === null ? "" : `${s.metric} ${withUnit(t.value, unit)}`)));
  renderFacts(st);
  st.el.params.replaceChildren(h("h2", {}, "Parameters"), kv(Object.entries(t.parameters).map(([k, v]) => [k, paramValue(v)]), "params"));
  st.el.metrics.replaceChildren(h("h2", {}, "Metrics"), t.metrics
    ? kv(Object.entries(t.metrics).sort().map(([k, v]) => [k, withUnit(v, unitOf(s, k))]), "metrics")
    : h("p", { class: "muted" }, FINISHED.includes(t.state) ? "No metrics." : "Not finished yet."));
  renderActions(st);
  renderCurve(st);
}

function renderFacts(st) {
  const t = st.trial;
  const lease = t.state === "active" && t.lease_expires_at
    ? `${when(t.lease_expires_at)} (in ${duration(-(Date.now() - Date.parse(t.lease_expires_at)) / 1000)})`
    : "—";
  st.el.facts.replaceChildren(h("h2", {}, "Lease and attempts"), kv([
    ["state", t.state],
    ["worker", t.worker_id || "—"],
    ["attempt", `${t.attempt}${t.attempt > 1 ? ` (${t.attempt - 1} earlier lease${t.attempt > 2 ? "s" : ""} expired or were released)` : ""}`],
    ["lease expires", lease],
    ["created", `${when(t.created_at)} (${ago(t.created_at)})`],
    ["started", t.started_at ? `${when(t.started_at)} (${ago(t.started_at)})` : "—"],
    ["finished", t.completed_at ? `${when(t.completed_at)} (${ago(t.completed_at)})` : "—"],
    ["duration", duration(trialDuration(t))],
    ["seed trial", t.is_seed ? "yes (given parameters)" : "no (suggested)"],
    t.infeasible_reason ? ["infeasible", t.infeasible_reason] : null,
    t.failure_reason ? ["failed", t.failure_reason] : null,
  ].filter(Boolean), "lease"));
}

function kv(rows, id) {
  return h("table", { class: "kv", id }, h("tbody", {}, rows.map(([k, v]) => h("tr", {}, h("th", {}, k), h("td", {}, v)))));
}

function renderActions(st) {
  const t = st.trial;
  const server = location.origin;
  const cmd = `autorl video ${t.id} --server ${server} --out trial-${t.id}.mp4`;
  const code = h("code", { id: "video-command" }, cmd);
  const copy = h("button", { type: "button", onclick: async () => {
    try {
      await navigator.clipboard.writeText(cmd);
      copy.textContent = "Copied";
    } catch {
      getSelection().selectAllChildren(code);
    }
  } }, "Copy");
  const download = t.has_artifact
    ? h("button", { type: "button", id: "download-policy", onclick: () => downloadPolicy(t.id) }, `Download policy (trial-${t.id}.zip)`)
    : h("p", { class: "muted" }, FINISHED.includes(t.state) ? "No policy was uploaded for this trial." : "The policy is uploaded when the trial finishes.");
  st.el.actions.replaceChildren(h("h2", {}, "Policy"), download,
    h("p", {}, "Render a rollout of this policy (needs the worker and report extras; set AUTORL_TOKEN first if the server has a token):"),
    h("div", { class: "command" }, code, copy));
}

async function downloadPolicy(id) {
  // Fetched with the bearer header, then saved from memory: the token never goes in a URL.
  const data = await blob(`/trials/${id}/artifact`);
  const url = URL.createObjectURL(data);
  const a = h("a", { href: url, download: `trial-${id}.zip` });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

function renderCurve(st) {
  const { trial: t, study: s } = st;
  const keys = [...new Set(t.measurements.flatMap((m) => Object.keys(m.metrics)))].sort();
  const sel = st.el.curveMetric;
  if (JSON.stringify([...sel.options].map((o) => o.value)) !== JSON.stringify(keys)) {
    const keep = sel.value || (keys.includes(s.metric) ? s.metric : keys[0]);
    sel.replaceChildren(...keys.map((k) => h("option", { value: k }, k)));
    sel.value = keys.includes(keep) ? keep : keys[0] || "";
  }
  const metric = sel.value;
  const unit = unitOf(s, metric);
  if (!st.chart) st.chart = chart(st.el.curve, "line", { xTitle: "training step" });
  const data = t.measurements.filter((m) => metric in m.metrics)
    .map((m) => ({ x: m.step, y: m.metrics[metric] }));
  setData(st.chart, [{ label: metric, data, borderColor: color(0), backgroundColor: color(0), pointRadius: 2 }],
    { yTitle: metric ? label(metric, unit) : "no points yet" });
}
