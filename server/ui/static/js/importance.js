// Parameter importance: the share of the fitness variance that each parameter explains alone
// (the correlation ratio eta squared, with numeric parameters cut into equal-count bins). Simple
// and model-free; it misses interactions, which the page says.
export const MIN_TRIALS = 10;

export function importance(params, trials) {
  const ys = trials.map((t) => t.value);
  const mean = ys.reduce((a, b) => a + b, 0) / ys.length;
  const total = ys.reduce((a, y) => a + (y - mean) ** 2, 0);
  return params.map((p) => {
    if (total === 0) return { name: p.name, value: 0 };
    const groups = p.type === "categorical" ? byValue(p, trials) : byBins(p, trials);
    let between = 0;
    for (const g of groups) {
      if (g.length === 0) continue;
      const m = g.reduce((a, b) => a + b, 0) / g.length;
      between += g.length * (m - mean) ** 2;
    }
    return { name: p.name, value: between / total };
  });
}

function byValue(p, trials) {
  const groups = new Map();
  for (const t of trials) {
    const k = String(t.parameters[p.name]);
    if (!groups.has(k)) groups.set(k, []);
    groups.get(k).push(t.value);
  }
  return [...groups.values()];
}

function byBins(p, trials) {
  const sorted = [...trials].sort((a, b) => a.parameters[p.name] - b.parameters[p.name]);
  const bins = Math.max(2, Math.min(10, Math.floor(sorted.length / 3)));
  const groups = Array.from({ length: bins }, () => []);
  sorted.forEach((t, i) => groups[Math.floor((i * bins) / sorted.length)].push(t.value));
  return groups;
}
