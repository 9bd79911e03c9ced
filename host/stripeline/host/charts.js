// stripeline dashboard: the charts (uPlot, bundled in vendor/): run charts with the recipe's limits, the live
// profile, belt speed and throughput. Values are numbers; titles and labels are set as text by uPlot.
"use strict";
(function () {
  const plots = new WeakMap();   // container element -> {u, key}
  const LIMIT = {stroke: "#c33", width: 1.5, dash: [6, 4], points: {show: false}};

  // one chart per container; rebuilt when its series change (a limit appears), else only its data is set
  function draw(el, key, opts, data) {
    const old = plots.get(el);
    if (old && old.key === key) { old.u.setData(data); return old.u; }
    if (old) old.u.destroy();
    const u = new uPlot(Object.assign({width: 360, height: 170, legend: {show: true}, cursor: {show: true}}, opts), data, el);
    plots.set(el, {u, key});
    return u;
  }

  // a measurement over the last parts (x: the part's seq), its limits as dashed lines (null: the recipe sets none)
  function run(el, name, points, limits) {
    const xs = points.map(p => p[0]), ys = points.map(p => p[1]);
    const [lo, hi] = Array.isArray(limits) ? limits : [null, null];
    const series = [{label: "seq"}, {label: name, stroke: "#23324a", width: 1, points: {show: true, size: 4}}];
    const data = [xs, ys];
    if (typeof lo === "number") { series.push(Object.assign({label: "min"}, LIMIT)); data.push(xs.map(() => lo)); }
    if (typeof hi === "number") { series.push(Object.assign({label: "max"}, LIMIT)); data.push(xs.map(() => hi)); }
    // the y range holds the limits too, so a part near a bound is seen against it
    const range = (u, dmin, dmax) => {
      const all = [dmin, dmax, lo, hi].filter(v => typeof v === "number" && isFinite(v));
      const a = Math.min(...all), b = Math.max(...all), pad = Math.max((b - a) * 0.08, 0.5);
      return [a - pad, b + pad];
    };
    draw(el, `run:${name}:${lo}:${hi}`, {title: name.replaceAll("_", " "), series,
      scales: {x: {time: false}, y: {range}}, axes: [{label: "part seq"}, {}]}, data);
    el.dataset.limits = [lo, hi].map(v => (v === null || v === undefined) ? "" : String(v)).join(",");
    el.dataset.points = String(xs.length);
  }

  // y against x, both numbers (the live profile in mm; belt speed and throughput against time)
  function line(el, title, xs, ys, {xlabel = "", ylabel = "", time = false, points = false} = {}) {
    draw(el, `line:${title}`, {title, scales: {x: {time}}, axes: [{label: xlabel}, {label: ylabel}],
      series: [{label: xlabel}, {label: ylabel, stroke: "#23324a", width: 1.5, points: {show: points, size: 3}}]},
      [xs, ys]);
    el.dataset.points = String(xs.length);
  }

  window.stripelineCharts = {run, line};
})();
