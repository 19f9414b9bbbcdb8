// Workers seen recently: what each runs, its throughput, its latest failed trial.
import { all, get } from "../api.js";
import { ago, duration, h, link, secondsSince } from "../util.js";

export const NAV = "workers";

export function mount(root) {
  const note = h("p", { class: "muted" });
  const table = h("div", { class: "table-wrap" });
  root.append(h("h1", {}, "Workers"), note, table);
  return { note, table };
}

export async function refresh(st) {
  const [list, studies] = await Promise.all([get("/workers"), all("/studies", "studies", {}, 100)]);
  const names = new Map(studies.map((s) => [s.id, s.name]));
  st.note.textContent = `${list.workers.length} worker${list.workers.length === 1 ? "" : "s"} seen in the last ${duration(list.seen_seconds)}.`;
  if (list.workers.length === 0) {
    st.table.replaceChildren(h("p", { class: "empty" }, "No worker has called in recently. Start one with `autorl-worker --server URL`."));
    return;
  }
  const head = h("tr", {}, ["worker", "last seen", "running", "completed (last hour)", "completed (all)", "last error"].map((c) => h("th", {}, c)));
  const rows = list.workers.map((w) => h("tr", { dataset: { workerId: w.id } },
    h("td", {}, w.id),
    h("td", { class: secondsSince(w.last_seen) > 120 ? "stale" : undefined }, ago(w.last_seen)),
    h("td", {}, w.trial_id === null ? "idle" : h("span", {}, link(`#/trials/${w.trial_id}`, `trial ${w.trial_id}`),
      w.study_id !== null ? h("span", { class: "muted" }, " of ", link(`#/studies/${w.study_id}`, names.get(w.study_id) || `study ${w.study_id}`)) : null)),
    h("td", { class: "num" }, String(w.completed_last_hour)),
    h("td", { class: "num" }, String(w.completed_total)),
    h("td", { class: "error-cell" }, w.last_error === null ? "—" : h("span", {},
      link(`#/trials/${w.last_error.trial_id}`, `trial ${w.last_error.trial_id}`), ` ${w.last_error.state} ${ago(w.last_error.at)}: `,
      h("span", { class: "reason" }, w.last_error.reason || "")))));
  st.table.replaceChildren(h("table", { class: "grid", id: "workers" }, h("thead", {}, head), h("tbody", {}, rows)));
}
