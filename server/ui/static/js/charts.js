// Thin helpers over the vendored Chart.js (window.Chart): one chart per canvas, updated in
// place on every refresh, no animation (a live page redraws often).
const Chart = window.Chart;

const PALETTE = ["#2563eb", "#dc2626", "#16a34a", "#9333ea", "#ea580c", "#0891b2", "#be185d",
  "#4d7c0f", "#7c3aed", "#b45309"];
export const color = (i) => PALETTE[i % PALETTE.length];

// xInteger: an axis of counts (trial numbers): whole-number ticks only (Chart.js would put 0.2,
// 0.4, ... between two trials).
export function chart(canvas, type, { xTitle, yTitle, xType = "linear", legend = false, xInteger = false, ...rest }) {
  return new Chart(canvas, {
    type,
    data: { datasets: [] },
    options: {
      animation: false,
      responsive: true,
      maintainAspectRatio: false,
      parsing: type === "bar" ? undefined : false,
      plugins: {
        legend: { display: legend, labels: { boxWidth: 10 } },
        tooltip: rest.tooltip || {},
      },
      scales: {
        x: { type: xType, title: { display: !!xTitle, text: xTitle }, ticks: xInteger ? { precision: 0 } : {} },
        y: { title: { display: !!yTitle, text: yTitle } },
      },
      indexAxis: rest.indexAxis,
      onClick: rest.onClick,
    },
  });
}

export function setData(ch, datasets, { xTitle, yTitle, xType, labels } = {}) {
  // Without parsing Chart.js takes the points as sorted by x (it fits the axes to the ends).
  if (ch.options.parsing === false) datasets.forEach((d) => d.data.sort((a, b) => a.x - b.x));
  ch.data.datasets = datasets;
  if (labels) ch.data.labels = labels;
  const x = ch.options.scales.x;
  if (xTitle !== undefined) x.title = { display: !!xTitle, text: xTitle };
  if (xType !== undefined && x.type !== xType) x.type = xType;
  if (yTitle !== undefined) ch.options.scales.y.title = { display: !!yTitle, text: yTitle };
  ch.update("none");
}
