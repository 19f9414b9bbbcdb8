// DOM building (text is always set as text, never parsed as HTML) and number formatting.

export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") el.className = v;
    else if (k === "dataset") Object.assign(el.dataset, v);
    else if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else el.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) {
    if (c === undefined || c === null || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

export const FINISHED = ["completed", "infeasible", "failed", "stopped"];
export const STATES = ["completed", "active", "queued", "infeasible", "failed", "stopped"];

export function num(v, digits = 4) {
  if (v === null || v === undefined || Number.isNaN(v)) return "—";
  const a = Math.abs(v);
  if (a !== 0 && (a >= 1e6 || a < 1e-3)) return v.toExponential(2);
  return v.toLocaleString("en-US", { maximumSignificantDigits: digits });
}

// Units of the RL metrics: a built-in task's objective is a distance or a height (metres), the
// standard objective is the environment's return; a declared env's objective (config.env) has
// metres only when it is "distance" or "height". Only for studies that `autorl` workers run.
function taskUnit(cfg) {
  if (!cfg.env) return "m";
  const objective = cfg.env.objective || "return";
  if (objective === "distance" || objective === "height") return "m";
  return objective === "return" ? "return" : "";
}

export function unitOf(study, metric) {
  const cfg = study.config || {};
  if (!cfg.task) return "";
  if (metric.startsWith("task_objective")) return taskUnit(cfg);
  if (metric.startsWith("standard_return")) return "return";
  if (metric.startsWith("episode_length")) return "steps";
  if (metric === "fitness") return cfg.objective === "standard" ? "return" : taskUnit(cfg);
  return "";
}

export function withUnit(v, unit) {
  if (v === null || v === undefined) return "—";
  if (!unit) return num(v);
  return unit === "m" ? `${num(v)} m` : `${num(v)} ${unit}`;
}

export function label(metric, unit) {
  return unit ? `${metric} (${unit === "m" ? "metres" : unit})` : metric;
}

export function duration(seconds) {
  if (seconds === null || seconds === undefined || !Number.isFinite(seconds)) return "—";
  const s = Math.max(0, Math.round(seconds));
  if (s < 60) return `${s} s`;
  const two = (big, bigUnit, small, smallUnit) => (small ? `${big} ${bigUnit} ${small} ${smallUnit}` : `${big} ${bigUnit}`);
  if (s < 3600) return two(Math.floor(s / 60), "min", s % 60, "s");
  if (s < 86400) return two(Math.floor(s / 3600), "h", Math.floor((s % 3600) / 60), "min");
  return two(Math.floor(s / 86400), "d", Math.floor((s % 86400) / 3600), "h");
}

export const secondsSince = (iso) => (iso ? (Date.now() - Date.parse(iso)) / 1000 : null);

export function ago(iso) {
  return iso ? `${duration(secondsSince(iso))} ago` : "—";
}

export function when(iso) {
  return iso ? new Date(iso).toLocaleString() : "—";
}

export function trialDuration(t) {
  if (!t.started_at) return null;
  const end = t.completed_at ? Date.parse(t.completed_at) : Date.now();
  return (end - Date.parse(t.started_at)) / 1000;
}

export function stateBadge(state) {
  return h("span", { class: `badge state-${state}` }, state);
}

export function link(href, text) {
  return h("a", { href }, text);
}

export function paramValue(v) {
  return typeof v === "number" ? num(v) : String(v);
}

// The experiment an `autorl run` study is an arm of: its config tag, else its name.
const ARM_LABELS = { ht: "HT", hp: "HP", autorl: "AutoRL", pbt: "PBT" };
export function armOf(study) {
  const tag = study.config && study.config.experiment;
  if (tag && tag.name && tag.arm) return { experiment: tag.name, arm: tag.arm };
  const m = /^(.+)-(ht|hp|autorl|pbt)$/.exec(study.name);
  return m ? { experiment: m[1], arm: m[2], byName: true } : null;
}
// The population arm by its rule (PBT or PB2), as `autorl report` names it.
export function armLabel(arm, study) {
  const rule = study && study.population && study.population.rule;
  if (arm === "pbt" && rule && rule !== "none") return rule.toUpperCase();
  return ARM_LABELS[arm] || arm;
}
